"""Forward and inverse kinematics of a BVH skeleton, vectorised over frames.

Forward: for each joint (parents before children) ``Q_global = Q_global[parent] * Q_local``
and ``p = p[parent] + R(Q_global[parent]) @ offset``, where ``Q_local`` comes
from the joint's rotation channels in its own order and the position
channels, when present, *replace* the offset on the axes they name (SPEC
section 2). The loop runs over joints (tens), never over frames.

Positions are cm in global BVH axes (X north, Y up, Z east); quaternions
``(s, x, y, z)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.rotations import (
    _AXIS,
    check_order,
    euler_matrix_entries_first,
    matrix_to_quat,
    quat_conj,
    quat_mul,
    quat_rotate,
    quat_to_euler,
    soa_matrix_to_quat,
)
from axisbridge.model.skeleton import Skeleton

__all__ = [
    "local_matrices",
    "local_quaternions",
    "joint_offsets",
    "forward_kinematics",
    "world_positions",
    "end_site_positions",
    "local_rotations",
    "motion_from_pose",
    "chain_matrix",
    "positions_from_globals",
]


def _check_motion(skeleton: Skeleton, motion: np.ndarray) -> np.ndarray:
    motion = np.asarray(motion, dtype=np.float64)
    if motion.ndim == 1:
        motion = motion[None]
    if motion.ndim != 2 or motion.shape[1] != skeleton.n_channels:
        raise SkeletonMismatchError(f"motion has shape {motion.shape}; the skeleton needs (frames, {skeleton.n_channels})")
    return motion


@dataclass(frozen=True)
class _Plan:
    """What FK needs of a skeleton, precomputed once (cached per Skeleton object).

    FK works in *depth order*: joints sorted by tree depth (stable), so each
    level is a contiguous slice and only the parents need gathering.
    ``rank[j]`` is joint j's position in that order.
    """

    rot_groups: tuple[tuple[str, np.ndarray, np.ndarray], ...]  # (order, depth-order positions, (n, 3) columns)
    partial: tuple[tuple[int, str, np.ndarray], ...]  # joints with 1-2 rotation channels
    pos_joints: np.ndarray  # depth-order position per replaced offset component
    pos_axes: np.ndarray  # axis (0..2) per replaced component
    pos_cols: np.ndarray  # MOTION column per replaced component
    offsets: np.ndarray  # (3, joints) offsets in depth order
    levels: tuple[tuple[int, int, np.ndarray], ...]  # (start, stop, parent positions) per depth >= 1
    rank: np.ndarray  # joint index -> depth-order position


def _rotation_order_groups(skeleton: Skeleton) -> tuple[dict[str, list[int]], list[tuple[int, str, np.ndarray]]]:
    """Joints with 3 rotation channels by order; 1-2 channel joints as (joint, order completed with the missing axes, columns)."""
    by_order: dict[str, list[int]] = {}
    partial = []
    for j, order in enumerate(skeleton.joint_rotation_orders):
        if len(order) == 3:
            by_order.setdefault(order, []).append(j)
        elif order:
            full = order + "".join(a for a in "XYZ" if a not in order)
            partial.append((j, full, skeleton.rotation_columns[j, : len(order)].copy()))
    return by_order, partial


@lru_cache(maxsize=128)
def _plan(skeleton: Skeleton) -> _Plan:
    n = skeleton.n_joints
    depth = np.zeros(n, dtype=int)
    for j, p in enumerate(skeleton.parents):
        depth[j] = 0 if p < 0 else depth[p] + 1
    order_of = np.argsort(depth, kind="stable")  # depth-order position -> joint
    rank = np.empty(n, dtype=np.intp)
    rank[order_of] = np.arange(n)
    by_order, partial_joints = _rotation_order_groups(skeleton)
    partial = [(int(rank[j]), full, cols) for j, full, cols in partial_joints]
    groups = tuple((o, rank[js], skeleton.rotation_columns[js].copy()) for o, js in by_order.items())
    pj, pa, pc = [], [], []
    for j in range(n):
        for axis in range(3):
            col = skeleton.position_columns[j, axis]
            if col >= 0:
                pj.append(rank[j])
                pa.append(axis)
                pc.append(col)
    parents = np.asarray(skeleton.parents)
    levels = []
    for d in range(1, int(depth.max(initial=0)) + 1):
        members = order_of[depth[order_of] == d]
        start = int(rank[members[0]])
        levels.append((start, start + members.size, rank[parents[members]]))
    return _Plan(
        groups,
        tuple(partial),
        np.array(pj, dtype=np.intp),
        np.array(pa, dtype=np.intp),
        np.array(pc, dtype=np.intp),
        np.ascontiguousarray(skeleton.offsets[order_of].T),
        tuple(levels),
        rank,
    )


def _pruned_plan(skeleton: Skeleton, plan: _Plan, joints: Sequence[int]) -> _Plan:
    """``plan`` restricted to ``joints`` and their ancestors, in the same (depth) order; ``rank`` -1 for the rest."""
    keep = np.zeros(skeleton.n_joints, dtype=bool)
    for j in joints:
        if not 0 <= j < skeleton.n_joints:
            raise IndexError(f"joint index {j} out of range for {skeleton.n_joints} joints")
        while j >= 0 and not keep[j]:
            keep[j] = True
            j = skeleton.parents[j]
    kept = np.flatnonzero(keep[np.argsort(plan.rank)])  # kept depth-order positions, ascending
    new = np.full(skeleton.n_joints, -1, dtype=np.intp)  # old depth-order position -> new one
    new[kept] = np.arange(kept.size)

    groups = tuple((o, new[pos][k], cols[k]) for o, pos, cols in plan.rot_groups if (k := new[pos] >= 0).any())
    partial = tuple((int(new[p]), full, cols) for p, full, cols in plan.partial if new[p] >= 0)
    pos_keep = new[plan.pos_joints] >= 0
    levels = []
    for start, stop, parents in plan.levels:
        members = np.arange(start, stop)[new[start:stop] >= 0]
        if members.size:  # a level's kept joints stay contiguous: the order is the full one, filtered
            levels.append((int(new[members[0]]), int(new[members[0]]) + members.size, new[parents[members - start]]))
    return _Plan(
        groups,
        partial,
        new[plan.pos_joints[pos_keep]],
        plan.pos_axes[pos_keep],
        plan.pos_cols[pos_keep],
        np.ascontiguousarray(plan.offsets[:, kept]),
        tuple(levels),
        new[plan.rank],
    )


def local_matrices(skeleton: Skeleton, motion: np.ndarray) -> np.ndarray:
    """(frames, joints, 3, 3) local rotation matrices from the rotation channels (identity where none)."""
    motion = _check_motion(skeleton, motion)
    plan = _plan(skeleton)
    return np.ascontiguousarray(_local_soa(plan, motion, skeleton.n_joints)[:, :, plan.rank].transpose(3, 2, 0, 1))


def _local_soa(plan: _Plan, motion: np.ndarray, n_joints: int) -> np.ndarray:
    """Local rotation matrices as structure-of-arrays (3, 3, joints in depth order, frames)."""
    frames = motion.shape[0]
    rot = np.zeros((3, 3, n_joints, frames))
    rot[0, 0] = rot[1, 1] = rot[2, 2] = 1.0
    by_col = motion.T  # (channels, frames): each channel a contiguous row
    for order, joints, cols in plan.rot_groups:
        entries = euler_matrix_entries_first(np.radians(by_col[cols.T]), order)  # angles (3, n, frames)
        for r in range(3):
            for n in range(3):
                rot[r, n, joints] = entries[r][n]
    for j, full, cols in plan.partial:
        angles = np.zeros((3, frames))
        angles[: cols.size] = np.radians(by_col[cols])
        entries = euler_matrix_entries_first(angles, full)
        for r in range(3):
            for n in range(3):
                rot[r, n, j] = entries[r][n]
    return rot


def local_quaternions(skeleton: Skeleton, motion: np.ndarray) -> np.ndarray:
    """(frames, joints, 4) local rotations from the rotation channels (identity where none)."""
    return matrix_to_quat(local_matrices(skeleton, motion))


def joint_offsets(skeleton: Skeleton, motion: np.ndarray) -> np.ndarray:
    """(frames, joints, 3) translation of each joint in its parent's frame (cm): position channels replace offsets."""
    motion = _check_motion(skeleton, motion)
    off = np.broadcast_to(skeleton.offsets, (motion.shape[0], skeleton.n_joints, 3)).copy()
    cols = skeleton.position_columns  # (joints, 3), -1 where the joint has no such channel
    joints, axes = np.nonzero(cols >= 0)
    if joints.size:
        off[:, joints, axes] = motion[:, cols[joints, axes]]
    return off


#: frames per block in batched FK: small enough to stay in cache, large enough to amortise the per-level calls
FK_BLOCK_FRAMES = 512


def _fk_block(skeleton: Skeleton, plan: _Plan, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global positions (3, joints, frames) cm and rotations (3, 3, joints, frames), structure-of-arrays.

    The frames axis is innermost, so every level's products run over
    contiguous rows (about twice as fast as stacks of small matrices), and
    joints are in depth order, so each level is a slice. Joints come back in
    skeleton order.
    """
    rot = _local_soa(plan, motion, skeleton.n_joints)
    off = np.empty((3, skeleton.n_joints, motion.shape[0]))
    off[:] = plan.offsets[:, :, None]
    if plan.pos_cols.size:
        off[plan.pos_axes, plan.pos_joints] = motion.T[plan.pos_cols]
    pos = off.copy()
    glob = rot  # roots keep their local rotation; children are overwritten level by level
    for start, stop, parents in plan.levels:
        g_parent = glob[:, :, parents]
        pos[:, start:stop] = pos[:, parents] + np.einsum("ijnf,jnf->inf", g_parent, off[:, start:stop])
        glob[:, :, start:stop] = np.einsum("ijnf,jknf->iknf", g_parent, rot[:, :, start:stop])
    return pos[:, plan.rank], glob[:, :, plan.rank]


def _to_frames(pos: np.ndarray, glob: np.ndarray, quaternions: bool) -> tuple[np.ndarray, np.ndarray]:
    """SoA block -> (frames, joints, 3) positions and (frames, joints, 4) quaternions or (frames, joints, 3, 3)."""
    p = pos.transpose(2, 1, 0)
    if quaternions:
        return p, soa_matrix_to_quat(glob).transpose(2, 1, 0)
    return p, glob.transpose(3, 2, 0, 1)


def forward_kinematics(skeleton: Skeleton, motion: np.ndarray, quaternions: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (frames, joints, 3) cm and rotations (frames, joints, 4) s, x, y, z.

    Joints at the same depth are composed together (rotation matrices), so
    the Python loop runs over tree depth (about a dozen levels), never over
    frames; long takes go in blocks of :data:`FK_BLOCK_FRAMES`. With
    ``quaternions=False`` the rotations come back as (frames, joints, 3, 3)
    matrices instead.
    """
    motion = _check_motion(skeleton, motion)
    plan = _plan(skeleton)
    n = motion.shape[0]
    pos = np.empty((n, skeleton.n_joints, 3))
    rot = np.empty((n, skeleton.n_joints, 4) if quaternions else (n, skeleton.n_joints, 3, 3))
    for a in range(0, n, FK_BLOCK_FRAMES):
        b = min(n, a + FK_BLOCK_FRAMES)
        p, g = _to_frames(*_fk_block(skeleton, plan, motion[a:b]), quaternions)
        pos[a:b] = p
        rot[a:b] = g
    return pos, rot


def world_positions(skeleton: Skeleton, motion: np.ndarray) -> np.ndarray:
    """Global joint positions only, (frames, joints, 3) cm (no quaternion conversion)."""
    motion = _check_motion(skeleton, motion)
    plan = _plan(skeleton)
    n = motion.shape[0]
    pos = np.empty((n, skeleton.n_joints, 3))
    for a in range(0, n, FK_BLOCK_FRAMES):
        b = min(n, a + FK_BLOCK_FRAMES)
        pos[a:b] = _fk_block(skeleton, plan, motion[a:b])[0].transpose(2, 1, 0)
    return pos


def end_site_positions(
    skeleton: Skeleton, positions: np.ndarray, quats: np.ndarray, joints: Sequence[str] | None = None
) -> dict[str, np.ndarray]:
    """Global End Site positions from FK output (..., joints, 3|4): joint name -> (..., 3) cm.

    ``joints`` limits the result to those joints' End Sites.
    """
    names = [n for n in skeleton.end_sites if joints is None or n in joints]
    if not names:
        return {}
    idx = [skeleton.index(n) for n in names]
    offsets = np.stack([skeleton.end_sites[n] for n in names])
    ends = positions[..., idx, :] + quat_rotate(quats[..., idx, :], offsets)
    return {n: ends[..., k, :] for k, n in enumerate(names)}


def global_rotations(skeleton: Skeleton, local_quats: np.ndarray) -> np.ndarray:
    """Global rotations (..., joints, 4) from parent-relative ones: ``Q_global = Q_parent_global Q_local``; the inverse of
    :func:`local_rotations` (a loop down the BVH order, parents first, each step vectorised over the leading axes)."""
    local = np.asarray(local_quats, dtype=np.float64)
    g = local.copy()
    for j, parent in enumerate(skeleton.parents):
        if parent >= 0:
            g[..., j, :] = quat_mul(g[..., parent, :], local[..., j, :])
    return g


def local_rotations(skeleton: Skeleton, global_quats: np.ndarray) -> np.ndarray:
    """Parent-relative rotations from global ones: ``Q_local = Q_parent* Q_global``; the root stays global."""
    g = np.asarray(global_quats, dtype=np.float64)
    parents = np.asarray(skeleton.parents)
    local = g.copy()
    child = np.nonzero(parents >= 0)[0]
    local[..., child, :] = quat_mul(quat_conj(g[..., parents[child], :]), g[..., child, :])
    return local


@dataclass(frozen=True)
class _IkPlan:
    """Per skeleton, what :func:`motion_from_pose` writes where (built once, cached)."""

    child: np.ndarray | slice  # joints with a parent (a slice when they are consecutive)
    child_parents: np.ndarray
    groups: tuple[tuple[str, np.ndarray | slice, np.ndarray | slice, int], ...]  # (order, joints, flat columns, count of
    # columns) of 3-channel joints; slices when consecutive
    partial: tuple[tuple[int, str, np.ndarray], ...]  # (joint, full order, columns) of 1-2 channel joints
    root_cols: np.ndarray  # MOTION columns of root position channels
    root_axes: np.ndarray  # their axes (0..2)
    root_values: np.ndarray  # their offset values (used without root_position and template)
    off_cols: np.ndarray  # MOTION columns of non-root position channels
    off_values: np.ndarray  # their offset values


def _run(idx: np.ndarray) -> np.ndarray | slice:
    """``idx`` as a slice when it is a run of consecutive indices (a view, no gather), else itself."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


@lru_cache(maxsize=128)
def _ik_plan(skeleton: Skeleton) -> _IkPlan:
    parents = np.asarray(skeleton.parents)
    by_order, partial = _rotation_order_groups(skeleton)
    groups = tuple(
        (o, _run(np.array(js, dtype=np.intp)), _run(cols), cols.size)
        for o, js in by_order.items()
        for cols in (skeleton.rotation_columns[js].reshape(-1).copy(),)
    )
    rc, ra, rv, oc, ov = [], [], [], [], []
    for j, parent in enumerate(skeleton.parents):
        for axis in range(3):
            col = int(skeleton.position_columns[j, axis])
            if col < 0:
                continue
            if parent < 0:
                rc.append(col)
                ra.append(axis)
                rv.append(float(skeleton.offsets[j][axis]))
            else:
                oc.append(col)
                ov.append(float(skeleton.offsets[j][axis]))
    child = np.nonzero(parents >= 0)[0]
    return _IkPlan(
        _run(child),
        parents[child],
        groups,
        tuple(partial),
        np.array(rc, dtype=np.intp),
        np.array(ra, dtype=np.intp),
        np.array(rv),
        np.array(oc, dtype=np.intp),
        np.array(ov),
    )


def motion_from_pose(
    skeleton: Skeleton,
    global_quats: np.ndarray,
    root_position: np.ndarray | None = None,
    template: np.ndarray | None = None,
) -> np.ndarray:
    """Inverse kinematics to BVH MOTION rows (frames, channels).

    Args:
        skeleton: the target layout; each joint's angles come out in its own order.
        global_quats: (frames, joints, 4) global rotations, BVH axes.
        root_position: (frames, 3) root position in cm (global BVH axes);
            default the root offset.
        template: (channels,) or (frames, channels) values for position
            channels of non-root joints (default: their offsets, as Axis
            Neuron writes them with displacement on).

    No loop over joints: one Euler conversion per rotation order, the column
    layout from a per-skeleton plan (cached).
    """
    g = np.asarray(global_quats, dtype=np.float64)
    if g.ndim == 2:
        g = g[None]
    if g.shape[1:] != (skeleton.n_joints, 4):
        raise SkeletonMismatchError(f"global rotations have shape {g.shape}; the skeleton needs (frames, {skeleton.n_joints}, 4)")
    plan = _ik_plan(skeleton)
    n_frames = g.shape[0]
    local = g.copy()
    if plan.child_parents.size:
        local[:, plan.child] = quat_mul(quat_conj(g[:, plan.child_parents]), g[:, plan.child])
    motion = np.zeros((n_frames, skeleton.n_channels))
    if template is not None:
        motion[:] = template
    # Rotations, grouped by order.
    for order, joints, cols, n_cols in plan.groups:
        motion[:, cols] = quat_to_euler(local[:, joints], order).reshape(n_frames, n_cols)
    for j, full, cols in plan.partial:
        motion[:, cols] = quat_to_euler(local[:, j], full)[:, : cols.size]
    # Positions: the root from root_position, the others from the template or offsets.
    if plan.root_cols.size:
        if root_position is not None:
            rp = np.asarray(root_position, dtype=np.float64).reshape(-1, 3)
            motion[:, plan.root_cols] = rp[:, plan.root_axes]
        elif template is None:
            motion[:, plan.root_cols] = plan.root_values
    if template is None and plan.off_cols.size:
        motion[:, plan.off_cols] = plan.off_values
    return motion


# Small-batch forward kinematics (the live path: a few frames per call, where numpy's per-call
# overhead, not arithmetic, sets the cost).


def _euler_monomials(order: str) -> np.ndarray:
    """(27, 9): the entries of ``R_i(a0) R_j(a1) R_k(a2)`` as sums of products ``u0[a] u1[b] u2[c]``, u = (cos, sin, 1)."""

    def parts(axis: int) -> list[np.ndarray]:
        b, d = (axis + 1) % 3, (axis + 2) % 3
        c, s, one = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
        c[b, b] = c[d, d] = 1.0
        s[b, d], s[d, b] = -1.0, 1.0
        one[axis, axis] = 1.0
        return [c, s, one]

    i, j, k = (parts(_AXIS[a]) for a in check_order(order))
    return np.stack([(i[a] @ j[b] @ k[c]).reshape(9) for a in range(3) for b in range(3) for c in range(3)])


def _affine_monomials(order: str) -> np.ndarray:
    """(27, 16): as :func:`_euler_monomials`, laid out as a row-major 4 x 4 transform (zero offset, last row 0 0 0 1)."""
    out = np.zeros((27, 4, 4))
    out[:, :3, :3] = _euler_monomials(order).reshape(27, 3, 3)
    out[26, 3, 3] = 1.0  # the monomial 1 * 1 * 1
    return out.reshape(27, 16)


_RAD_PER_DEG = np.pi / 180.0


class SmallBatchFk:
    """Global 4 x 4 joint transforms of a few frames at once, in a few dozen numpy calls.

    The same kinematics as :func:`forward_kinematics` (local ``R_i(a0) R_j(a1)
    R_k(a2)`` per joint, then ``T = T_parent @ T_local`` level by level in
    tree-depth order), arranged for small batches: every joint's Euler
    matrix is one product of the 27 monomials of (cos, sin, 1) of its three
    angles with a constant (27, 9) matrix (one matrix product per rotation
    order), a joint's rotation and position are composed in one 4 x 4
    product per level, and the work buffers are kept per batch size.
    Results agree with :func:`forward_kinematics` to rounding (~1e-15).

    ``transforms(motion)`` returns a (frames, joints, 4, 4) buffer, joints in
    depth order (index axis 1 with :attr:`rank`; frames first, so a gather
    of joints is one contiguous block per frame); the next call of the same
    batch size overwrites it.

    ``joints`` (indices or names) limits the work to those joints and their
    ancestors (the tree pruned to what they need: fewer joints per level and,
    when the deepest chains go, fewer levels); every computed transform is
    the one the full skeleton gives, to rounding (the same products, though
    batched in other shapes, so a BLAS may round them differently). The
    buffer then holds the computed joints only: :attr:`rank` is -1 for the
    others and :attr:`joints` lists the computed ones in buffer order.
    """

    def __init__(self, skeleton: Skeleton, joints: Sequence[int | str] | None = None) -> None:
        plan = _plan(skeleton)
        if joints is not None:
            wanted = []
            for j in joints:
                if isinstance(j, str):
                    wanted.append(skeleton.index(j))
                elif isinstance(j, (int, np.integer)) and not isinstance(j, bool):
                    wanted.append(int(j))
                else:
                    raise TypeError(f"joints: {j!r} is neither a joint name nor an integer index")
            plan = _pruned_plan(skeleton, plan, wanted)
        n = plan.offsets.shape[1]
        computed = np.flatnonzero(plan.rank >= 0)
        #: skeleton joint index of each buffer row (depth order)
        self.joints: tuple[int, ...] = tuple(computed[np.argsort(plan.rank[computed])].tolist())
        self.n_channels = skeleton.n_channels
        self.rank = plan.rank
        zero_col = skeleton.n_channels  # an extra, always-zero column of the value buffer
        cols = np.full((n, 3), zero_col, dtype=np.intp)
        orders = [""] * n
        for order, members, jcols in plan.rot_groups:
            cols[members] = jcols
            for j in members:
                orders[j] = order
        for j, full, jcols in plan.partial:
            cols[j, : jcols.size] = jcols
            orders[j] = full
        first = next((o for o in orders if o), "XYZ")
        orders = [o or first for o in orders]  # no rotation channel: zero angles in any order, the identity
        self._cols_t = np.ascontiguousarray(cols.T)
        groups: dict[str, list[int]] = {}
        for j, o in enumerate(orders):
            groups.setdefault(o, []).append(j)
        self._groups = (
            tuple((_affine_monomials(o), slice(None)) for o in groups)
            if len(groups) == 1
            else tuple((_affine_monomials(o), np.array(js, dtype=np.intp)) for o, js in groups.items())
        )
        local = np.zeros((n, 4, 4))
        local[:, :3, 3] = plan.offsets.T
        local[:, 3, 3] = 1.0
        self._local = local
        self._pos = (plan.pos_joints, plan.pos_axes, plan.pos_cols) if plan.pos_cols.size else None
        self._n_roots = plan.levels[0][0] if plan.levels else n
        levels = []
        for start, stop, parents in plan.levels:
            p: slice | np.ndarray = parents
            if np.all(parents == parents[0]):
                p = slice(int(parents[0]), int(parents[0]) + 1)  # one parent: broadcast, no gather
            elif np.all(np.diff(parents) == 1):
                p = slice(int(parents[0]), int(parents[-1]) + 1)
            levels.append((start, stop, p))
        self._levels = tuple(levels)
        self._buffers: dict[int, _FkWork] = {}

    def _work(self, frames: int) -> _FkWork:
        """The buffers of a batch of ``frames`` and every view :meth:`transforms` works through (made once)."""
        work = self._buffers.get(frames)
        if work is None:
            n = self._local.shape[0]
            vals = np.zeros((frames, self.n_channels + 1))  # frames x channels, the last channel 0
            u = np.ones((3, 3, frames * n))  # per angle: cos, sin, 1 of (frames x joints)
            local = np.empty((frames, n, 4, 4))
            local[:] = self._local
            glob = np.empty((frames, n, 4, 4))
            angles = np.empty((frames, 3, n))
            pairs = np.empty((3, 3, frames * n))
            mono = np.empty((9, 3, frames * n))
            levels: list[tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]] = []
            for start, stop, parents in self._levels:
                if isinstance(parents, slice):
                    levels.append((glob[:, parents], None, local[:, start:stop], glob[:, start:stop]))
                else:
                    levels.append((np.empty((frames, parents.size, 4, 4)), parents, local[:, start:stop], glob[:, start:stop]))
            work = self._buffers[frames] = _FkWork(
                vals[:, :-1],
                vals,
                angles,
                angles.transpose(1, 0, 2),
                u[:, 0].reshape(3, frames, n),
                u[:, 1].reshape(3, frames, n),
                (u[0, :, None], u[1, None, :], pairs, pairs.reshape(9, 1, -1), u[2, None, :], mono),
                mono.reshape(27, -1).T,
                local,
                local.reshape(-1, 16),
                local[:, :, :3, 3],
                (glob[:, : self._n_roots], local[:, : self._n_roots]),
                tuple(levels),
                glob,
            )
        return work

    def transforms(self, motion: np.ndarray) -> np.ndarray:
        """(frames, joints, 4, 4) global transforms (cm), joints in depth order; a reused buffer."""
        frames = motion.shape[0]
        w = self._work(frames)
        local = w.local
        np.multiply(motion, _RAD_PER_DEG, out=w.radians)  # every channel in radians (as np.radians does)
        np.take(w.vals, self._cols_t, axis=1, out=w.angles)
        np.cos(w.angles_t, out=w.cos)  # (3 angles, frames, joints)
        np.sin(w.angles_t, out=w.sin)
        a0, a1, pairs, pairs9, a2, mono = w.mono
        np.multiply(a0, a1, out=pairs)
        np.multiply(pairs9, a2, out=mono)  # (27, frames x joints)
        for coef, js in self._groups:
            if isinstance(js, slice):  # one order: the product writes whole 4 x 4 rows, then the offsets
                np.matmul(w.mono_t, coef, out=w.local_flat)
                w.offsets[...] = self._local[:, :3, 3]
            else:
                rows = mono.reshape(27, frames, -1)[:, :, js].reshape(27, -1)
                local[:, js, :3, :3] = (rows.T @ coef.reshape(27, 4, 4)[:, :3, :3].reshape(27, 9)).reshape(frames, -1, 3, 3)
        if self._pos is not None:
            pj, pa, pc = self._pos
            local[:, pj, pa, 3] = motion.take(pc, axis=1)
        roots_out, roots_in = w.roots
        roots_out[...] = roots_in
        glob = w.glob
        for parent, gather, child, out in w.levels:
            if gather is not None:
                np.take(glob, gather, axis=1, out=parent)
            np.matmul(parent, child, out=out)
        return glob


@dataclass(slots=True)
class _FkWork:
    """:class:`SmallBatchFk`'s buffers for one batch size, and the views of them it computes through."""

    radians: np.ndarray  # (frames, channels): the values in radians
    vals: np.ndarray  # the same with an extra zero channel (the angle of a missing rotation channel)
    angles: np.ndarray  # (frames, 3, joints): each joint's three angles
    angles_t: np.ndarray  # (3, frames, joints) view of it
    cos: np.ndarray  # (3, frames, joints) views of the monomial factors
    sin: np.ndarray
    mono: tuple[np.ndarray, ...]  # the factors' views and the products' buffers of the 27 monomials
    mono_t: np.ndarray  # (frames x joints, 27)
    local: np.ndarray  # (frames, joints, 4, 4) local transforms
    local_flat: np.ndarray  # (frames x joints, 16)
    offsets: np.ndarray  # (frames, joints, 3) view: the translation column
    roots: tuple[np.ndarray, np.ndarray]  # the roots' global and local transforms
    levels: tuple[tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray], ...]  # parents (gathered into when indices), children, out
    glob: np.ndarray  # (frames, joints, 4, 4) global transforms


def chain_matrix(skeleton: Skeleton) -> np.ndarray:
    """(joints, joints) 0/1 matrix: row j marks j and its non-root ancestors (positions = M @ rotated offsets)."""
    m = np.zeros((skeleton.n_joints, skeleton.n_joints))
    for j in range(skeleton.n_joints):
        k = j
        while k >= 0 and skeleton.parents[k] >= 0:
            m[j, k] = 1.0
            k = skeleton.parents[k]
    return m


@lru_cache(maxsize=128)
def _offset_plan(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The non-root joints, their parents and their offsets (cm), for :func:`positions_from_globals`."""
    parents = np.asarray(skeleton.parents)
    child = np.flatnonzero(parents >= 0)
    return child, parents[child], skeleton.offsets[child]


def positions_from_globals(
    skeleton: Skeleton, global_quats: np.ndarray, chain: np.ndarray | None = None, root: np.ndarray | None = None
) -> np.ndarray:
    """(..., joints, 3) joint positions in cm from global rotations (..., joints, 4): one pose or a batch of poses.

    ``p_j = p_parent + R(g_parent) offset_j``: every offset is rotated at once, then summed
    down the chains with :func:`chain_matrix` (one matrix product, no loop over joints).
    ``root``: (..., 3) position added to every joint (default: the root at 0).
    """
    child, child_parents, child_offsets = _offset_plan(skeleton)
    rotated = np.zeros(global_quats.shape[:-1] + (3,))
    rotated[..., child, :] = quat_rotate(global_quats[..., child_parents, :], child_offsets)
    pos = (chain if chain is not None else chain_matrix(skeleton)) @ rotated
    if root is not None:
        pos += np.asarray(root)[..., None, :]
    out: np.ndarray = pos
    return out
