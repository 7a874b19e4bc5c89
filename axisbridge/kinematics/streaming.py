"""Per-frame converters for live streams (used by the hub's pipeline).

:class:`LiveCalc` turns BVH values into calc frames causally, for one or
many actors of one skeleton at once: per actor it keeps the two frames
before the newest one (bone positions, X, rotations, the feet's heel and toe points) and
computes the newest row as :func:`~axisbridge.kinematics.calc_convert.calc_arrays`
does on that three-frame window (backward differences; the same quantities,
arranged for small batches), so V lags half a frame and A one frame. Steps
may differ from frame to frame (a lost frame): each row takes its actor's
own step ``dt`` (seconds since its previous frame), and A the second
difference on uneven steps. A history (a new actor, or an actor whose stream
broke: :meth:`LiveCalc.restart`) computes no derivative across its start: on
its first frame V = W = 0, on its first two frames A is gravity alone (the
causal file convention, so live and file conversions agree to rounding,
1e-9). X's origin is each actor's first hip position; the floor for foot
contact is the lowest foot point seen so far; a restart keeps both.

Converting several actors in one call costs about what one costs: the numpy
work is vectorised over the batch.

:class:`LiveBvh` turns calc frames into BVH values by inverse kinematics.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.axes import CM_PER_M, GRAVITY, UP_BVH, bvh_to_ned
from axisbridge.kinematics.calc_convert import CONTACT_HEIGHT_CM, CONTACT_SPEED_M_S, calc_to_motion, contact_points, foot_joints
from axisbridge.kinematics.fk import SmallBatchFk
from axisbridge.kinematics.rotations import quat_conj, quat_mul, quat_to_matrix
from axisbridge.kinematics.sensor import SensorModel
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.presets import calc_bones_for
from axisbridge.model.skeleton import Skeleton

__all__ = ["LiveCalc", "LiveBvh"]


# matrix -> quaternion (Shepperd) in one product: a transform's 16 entries (row major, the last
# the constant 1) -> 4 diagonal combinations, 1 + each, and the 6 off-diagonal sums and differences
_SHEPPERD = np.zeros((16, 14))
for _c, _signs in enumerate(((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))):
    for _k, _sg in zip((0, 5, 10), _signs):
        _SHEPPERD[_k, _c] = _SHEPPERD[_k, 4 + _c] = _sg
    _SHEPPERD[15, 4 + _c] = 1.0
for _c, (_a, _b, _sign) in enumerate(((9, 6, -1), (2, 8, -1), (4, 1, -1), (1, 4, 1), (2, 8, 1), (6, 9, 1))):
    _SHEPPERD[_a, 8 + _c] = 1.0
    _SHEPPERD[_b, 8 + _c] = _sign
# the 4 diagonal combinations whose argmax picks the case (the largest of s, x, y, z), then per case the 4
# numerators and r^2 (5 columns each): one product gives every case, one gather of the flat result the best one's
_SHEPPERD_PICK = np.array([[4, 8, 9, 10, 4], [8, 5, 11, 12, 5], [9, 11, 6, 13, 6], [10, 12, 13, 7, 7]], dtype=np.intp)
_SHEPPERD_CASES = np.ascontiguousarray(_SHEPPERD[:, np.r_[0:4, _SHEPPERD_PICK.reshape(-1)]])  # (16, 24)
# conj(a) * b as a matrix of a applied to b: rows gather a's components with these signs
_CONJ_MUL = np.zeros((4, 16))  # a (4,) -> the (4, 4) matrix of conj(a) * . (row major)
for _r, (_idx, _row_signs) in enumerate(
    zip(((0, 1, 2, 3), (1, 0, 3, 2), (2, 3, 0, 1), (3, 2, 1, 0)), ((1, 1, 1, 1), (-1, 1, 1, -1), (-1, -1, 1, 1), (-1, 1, -1, 1)))
):
    for _col, (_i, _g) in enumerate(zip(_idx, _row_signs)):
        _CONJ_MUL[_i, 4 * _r + _col] = _g
_FIVE = np.arange(5)
_GRAVITY_UP = GRAVITY * UP_BVH
_NED_CM = bvh_to_ned(np.eye(3)) + 0.0  # BVH cm -> N-E-D m as a right factor (+ 0.0: no -0 entries)


_Plan = tuple[list[int], list[int], "np.ndarray | None", "slice | np.ndarray", list[int]]
"""What :meth:`LiveCalc.push_many` derives from an actor tuple: slots, sort order, inverse order, window selection, sorted slots."""


class LiveCalc:
    """Causal BVH -> calc for the actors of one skeleton.

    Args:
        skeleton: the actors' skeleton (one layout and offsets).
        bones: calc bone order (default :func:`~axisbridge.model.presets.calc_bones_for`).
        frame_time: seconds between frames (the stream's nominal rate).
        sensor: virtual sensor mounting (default identity).

    Per call the work is a fixed few dozen numpy operations whatever the
    number of actors (numpy's per-call overhead, not arithmetic, dominates
    at these sizes): forward kinematics of the batch with
    :class:`~axisbridge.kinematics.fk.SmallBatchFk` (4 x 4 transforms, one
    product per tree level), pruned to the joints the result needs (the
    bones, the feet, the root and their ancestors: with the 21 Axis bones
    the 38 finger joints and their 4 extra levels are skipped), one gather
    of the bones' and feet's transforms, one Shepperd matrix -> quaternion
    conversion (every case in one product, the best one in one gather), and
    the newest row's derivatives from a per-actor window of the two previous
    frames kept in one array (bone positions, the feet's heel and toe points, X, rotations, the
    sign continuity and the floor side by side), so a window update is two
    copies. X is one affine product per actor (N-E-D axes, the origin and
    the cm -> m scale in one 4 x 3 matrix); A (specific force) comes from
    the bones' rotation matrices, W and the sign continuity of Q (the
    window's, as in :func:`calc_arrays`) from ``conj(q1) q2``, one matrix
    product and one contraction.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        bones: Sequence[str] | None = None,
        frame_time: float = DEFAULT_CALC_FRAME_TIME,
        sensor: SensorModel | None = None,
    ) -> None:
        self.skeleton = skeleton
        self.bones = tuple(bones) if bones is not None else calc_bones_for(skeleton)
        self.frame_time = frame_time
        self.sensor = sensor
        self._feet = foot_joints(skeleton)
        self._idx = np.array([skeleton.index(b) for b in self.bones], dtype=np.intp)
        root = skeleton.parents.index(-1)
        # forward kinematics of what is needed only: the bones, the feet, the root (X's origin) and their ancestors
        self._fk = SmallBatchFk(skeleton, [*self._idx.tolist(), *(self._feet or ()), root])
        rank = self._fk.rank
        self._root_rank = int(rank[root])
        n = len(self.bones)
        self._n = n
        self._bone_rank = rank[self._idx]
        self._feet_rank = rank[list(self._feet or ())]
        m = n + 2 * self._feet_rank.size  # positions in a record: the bones, then the feet's heel and toe points
        self._mount_matrix: np.ndarray | None
        self._mount_sandwich: np.ndarray | None
        if sensor is not None:
            mq = sensor.mounting_quats(self.bones)
            self._mount_matrix = quat_to_matrix(mq)  # R(q m) = R(q) R(m)
            basis = np.eye(4)
            # conj(q1 m) (q2 m) = conj(m) [conj(q1) q2] m: a linear map of conj(q1) q2, per bone
            self._mount_sandwich = np.stack([quat_mul(quat_mul(quat_conj(mq), basis[k][None]), mq) for k in range(4)], axis=-1)
        else:
            self._mount_matrix = self._mount_sandwich = None
        ft = frame_time
        if self._feet is not None:
            _joints, offsets = contact_points(skeleton, self._feet)
            points = np.ones((2, 2, 4))
            points[..., :3] = offsets.reshape(2, 2, 3)
            self._feet_points = points  # per foot, its heel and toe in homogeneous foot coordinates
            # foot_contact's two ramps side by side, (height above the floor, distance moved in a frame) per point
            self._ramp_hi = np.array([CONTACT_HEIGHT_CM[1], CONTACT_SPEED_M_S[1] * ft])
            self._ramp_gain = 1.0 / np.array(
                [CONTACT_HEIGHT_CM[1] - CONTACT_HEIGHT_CM[0], (CONTACT_SPEED_M_S[1] - CONTACT_SPEED_M_S[0]) * ft]
            )
            # the same ramps on (height, speed in m/s), for rows whose step is not frame_time
            self._ramp_hi_speed = np.array([CONTACT_HEIGHT_CM[1], CONTACT_SPEED_M_S[1]])
            self._ramp_gain_speed = 1.0 / np.array(
                [CONTACT_HEIGHT_CM[1] - CONTACT_HEIGHT_CM[0], CONTACT_SPEED_M_S[1] - CONTACT_SPEED_M_S[0]]
            )
        # per slot, the two frames before the newest one (oldest first), each a record: positions (m, BVH
        # axes) of the bones then the feet's heel and toe points, X (m, N-E-D from the origin), raw global rotations, per bone the
        # sign of q . q_previous (+1 for a first frame), the floor (cm, the lowest foot point so far), the step (s) from the
        # frame before, and the frames of the history up to this one (0: a window filled at a history's start, 2 at most)
        self._cols = (3 * m, 3 * m + 3 * n, 3 * m + 7 * n, 3 * m + 8 * n)  # starts of X, q, sign, floor
        self._cdt = self._cols[3] + 1
        self._cage = self._cdt + 1
        self._width = self._cage + 1
        self._win = np.zeros((2, 0, self._width))
        self._origin = np.zeros((0, 3))
        self._xmap = np.zeros((0, 4, 3))  # per slot: homogeneous position (cm) -> X (m, N-E-D from the origin)
        self._slots: dict[str, int] = {}
        self._fresh: set[int] = set()  # slots whose next frame starts a new history (a new origin and floor)
        self._restart: set[int] = set()  # slots whose next frame starts new derivatives (origin and floor kept)
        self._rows: dict[int, tuple[np.ndarray, ...]] = {}  # per batch size: record row buffer, gather rows, ramp buffer
        self._batches: dict[tuple[str, ...], _Plan] = {}  # per actor tuple: what push_many derives from it (slots never move)

    def slot(self, actor: str) -> int:
        """The state slot of ``actor`` (created on first use)."""
        slot = self._slots.get(actor)
        if slot is None:
            slot = self._slots[actor] = len(self._slots)
            self._win = _grow(self._win, 1)
            self._origin = _grow(self._origin, 0)
            self._xmap = _grow(self._xmap, 0)
            self._fresh.add(slot)
        return slot

    def reset(self, actor: str | None = None) -> None:
        """Forget the history of ``actor`` (or of all): a new origin and floor at its next frame."""
        for name in list(self._slots) if actor is None else [actor]:
            if name in self._slots:
                self._fresh.add(self._slots[name])

    def restart(self, actor: str) -> None:
        """Start new derivatives at ``actor``'s next frame (a break in its stream); X's origin and the floor stay."""
        if actor in self._slots:
            self._restart.add(self._slots[actor])

    def push(self, values: np.ndarray, actor: str = "", dt: float | None = None) -> CalcData:
        """One-frame calc data for the next BVH ``values`` (channels,) of ``actor``, ``dt`` s after its previous one."""
        return self.push_many([actor], np.asarray(values, dtype=np.float64)[None], None if dt is None else np.array([dt]))

    def push_many(
        self, actors: Sequence[str], values: np.ndarray, dt: np.ndarray | None = None, restart: np.ndarray | None = None
    ) -> CalcData:
        """Calc data for the next frame of each of ``actors`` (distinct), row i for actors[i].

        ``values`` is (len(actors), channels); ``dt`` (len(actors),) the
        seconds since each actor's previous frame (positive; ignored on a
        history's first frame), default ``frame_time``; ``restart``
        (len(actors),) bool: rows that start new derivatives, as
        :meth:`restart` before the call. The returned CalcData
        has one "frame" per actor; take row i with ``calc.frame(i)``. Raises
        :class:`~axisbridge.errors.SkeletonMismatchError` when ``values`` does
        not have that shape, ValueError for no actors or a repeated one.
        """
        key = tuple(actors)
        if not key:
            raise ValueError("push_many needs at least one actor")
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (len(key), self.skeleton.n_channels):
            raise SkeletonMismatchError(
                f"push_many: values have shape {values.shape}; {len(key)} actor(s) of skeleton "
                f"{self.skeleton.name or 'unnamed'!r} need ({len(key)}, {self.skeleton.n_channels})"
            )
        plan = self._batches.get(key)
        if plan is None:
            plan = self._batch_plan(key)
        slot_list, order, inverse, sel, slots_sorted = plan
        if restart is not None and restart.any():
            self._restart.update(slot_list[k] for k in np.flatnonzero(restart))
        steps = np.full(len(key), self.frame_time) if dt is None else np.asarray(dt, dtype=np.float64).reshape(len(key))
        if inverse is not None:
            values = values[order]
            steps = steps[order]
        out = self._step(values, steps, sel, slots_sorted)
        if inverse is not None:
            out = tuple(a[inverse] for a in out)
        # fresh float64 arrays of the checked shapes: CalcData's checks and conversions are skipped
        origin = self._origin[slot_list[0]].copy() if len(slot_list) == 1 else None
        X, V, Q, A, W, contact = out
        return CalcData.trusted(self.bones, X, V, Q, A, W, contact, self.frame_time, [], self.skeleton.name, origin)

    def _batch_plan(self, actors: tuple[str, ...]) -> _Plan:
        """Slots, sort order, inverse order (None: already sorted) and window selection of a batch (cached)."""
        slot_list = [self.slot(a) for a in actors]
        if len(set(slot_list)) != len(slot_list):
            raise ValueError("push_many needs distinct actors; push repeated actors in separate calls")
        # work on the slots in ascending order; when they are consecutive (the usual batch: every
        # actor once) the window updates are slices, not gathers and scatters
        order = sorted(range(len(slot_list)), key=slot_list.__getitem__)
        inverse = None
        if any(k != i for i, k in enumerate(order)):
            inverse = np.empty(len(order), dtype=np.intp)
            inverse[order] = np.arange(len(order))
        slots_sorted = [slot_list[k] for k in order]
        first, last = slots_sorted[0], slots_sorted[-1]
        sel: slice | np.ndarray
        if last - first == len(slot_list) - 1:
            sel = slice(first, last + 1)
        else:
            sel = np.array(slots_sorted, dtype=np.intp)
        if len(self._batches) >= 256:
            self._batches.clear()
        plan = self._batches[actors] = (slot_list, order, inverse, sel, slots_sorted)
        return plan

    def _step(self, values: np.ndarray, dt: np.ndarray, sel: slice | np.ndarray, slots_sorted: list[int]) -> tuple[np.ndarray, ...]:
        """X, V, Q, A, W, contact of the newest frame of slots ``sel`` (ascending), ``dt`` (s) after their previous ones.

        The same quantities as :func:`calc_arrays` on the three-frame window
        (backward differences, sign continuity from the window's first
        frame), restricted to what its last row needs, so the numbers agree
        with it (and with the causal file conversion) to rounding. The
        positions whose second difference gives A are computed exactly as
        the file conversion's arrangement would (cm / 100 of the same
        products), since that difference amplifies rounding ~10^4-fold; on
        equal steps A is that conversion's very expression.
        """
        b, n = values.shape[0], self._n
        cx, cq, cs, cf = self._cols
        work = self._rows.get(b)
        if work is None:
            # per matrix, the flat index of its first case column in the Shepperd product, and a case's 5 columns
            first = (24 * np.arange(b * n) + 4)[:, None]
            work = self._rows[b] = (np.empty((b, self._width)), first, np.empty((b, 2, 2, 2)))
        row, first, ramp = work
        glob = self._fk.transforms(values)  # (actors, joints in depth order, 4, 4)
        tb = glob.take(self._bone_rank, axis=1)  # (actors, bones, 4, 4), C order (glob[:, rank] would not be)
        x2 = np.divide(tb[..., :3, 3], CM_PER_M, out=row[:, : 3 * n].reshape(b, n, 3))  # m, BVH axes
        if self._feet is not None:
            tf = glob.take(self._feet_rank, axis=1)  # (actors, 2, 4, 4)
            points = np.einsum("afij,fpj->afpi", tf[..., :3, :], self._feet_points)  # (actors, foot, heel / toe, 3) cm
            np.divide(points, CM_PER_M, out=row[:, 3 * n : cx].reshape(b, 2, 2, 3))
        # quaternions (s >= 0), Shepperd: per matrix the best conditioned of the four formulas
        k = tb.reshape(b * n, 16) @ _SHEPPERD_CASES
        case = k[:, :4].argmax(axis=1)[:, None]
        case *= 5
        case += first
        picked = k.reshape(-1).take(case + _FIVE)  # (b n, 5): the 4 numerators and r^2
        h = np.sqrt(picked[:, 4:])
        np.divide(0.5, h, out=h)
        # s >= 0: h takes the sign of s's numerator (+ 0.0 turns -0.0 into +0.0: s = -0 is not flipped)
        np.copysign(h, picked[:, :1] + 0.0, out=h)
        q = picked[:, :4]
        q *= h
        q2 = row[:, cq:cs].reshape(b, n, 4)
        q2[...] = q.reshape(b, n, 4)
        win, fresh, restart = self._win, self._fresh, self._restart
        new: list[int] = []
        if fresh or restart:
            new = [i for i, s in enumerate(slots_sorted) if s in fresh or s in restart]
        if new:
            new_slots = np.array([slots_sorted[i] for i in new], dtype=np.intp)
            first = [i for i in new if slots_sorted[i] in fresh]
            if first:
                first_slots = np.array([slots_sorted[i] for i in first], dtype=np.intp)
                origin = glob[first, self._root_rank, :3, 3]
                self._origin[first_slots] = origin
                self._xmap[first_slots, :3] = _NED_CM
                self._xmap[first_slots, 3] = -origin @ _NED_CM
                win[1, first_slots, cf] = np.inf
            fresh -= set(new_slots.tolist())
            restart -= set(new_slots.tolist())
        # X (N-E-D metres from the origin): [p, 1] @ (scale and axes; the origin's offset)
        X = tb[:, :, :, 3] @ self._xmap[sel]
        row[:, cx:cq].reshape(b, n, 3)[...] = X  # kept in the record so the next frame reuses it
        if new:
            # a history's first frame: the window is that frame three times (the floor carried over unless new)
            row[new, cs:cf] = 1.0
            floor = win[1, new_slots, cf]
            row[new, cf] = np.where(np.isfinite(floor), floor, np.inf)  # a floor spoilt by a dropped frame starts again
            row[new, self._cdt] = 0.0
            row[new, self._cage] = 0.0
            win[:, new_slots] = row[new]
        old = win[:, sel]  # (2, actors, width): a view when sel is a slice
        x0 = old[0, :, : 3 * n].reshape(b, n, 3)
        x1 = old[1, :, : 3 * n].reshape(b, n, 3)
        X1 = old[1, :, cx:cq].reshape(b, n, 3)
        q1 = old[1, :, cq:cs].reshape(b, n, 4)
        age = old[1, :, self._cage]  # frames of the history before this one (at most 2)
        youngest = age.min()  # 2: every row has a previous frame and the one before it
        if youngest < 1:
            dt = np.where(age > 0, dt, 1.0)  # V = W = 0 there: the window holds this frame itself
        V = np.subtract(X, X1)
        V /= dt[:, None, None]
        # conj(q1) q2 (raw rotations, s >= 0): its scalar part q1 . q2 gives the sign continuity, the whole W
        left = q1.reshape(-1, 4) @ _CONJ_MUL  # conj(q1) * . as a (4, 4) matrix, row major
        rel = np.einsum("nij,nj->ni", left.reshape(-1, 4, 4), q).reshape(b, n, 4)
        # Q: quat_continuous over the window (q0 has s >= 0): only signs change, by sign(q1 . q0)
        # (kept from the previous frame) times sign(q2 . q1) (+ 0.0: a dot of -0 is no flip)
        step = np.copysign(1.0, rel[..., 0] + 0.0, out=row[:, cs:cf])
        Q = q2 * (old[1, :, cs:cf] * step)[..., None]
        # A: specific force in module axes, R(q m)^T (a + g up) / g; the second difference in the file
        # conversion's order of operations on equal steps, the uneven-step form otherwise, and no
        # linear acceleration before a history's third frame
        dt1 = old[1, :, self._cdt]
        if (dt1 == dt).all():
            accel = np.multiply(x1, 2.0)
            np.subtract(x2, accel, out=accel)
            accel += x0
            accel /= (dt * dt)[:, None, None]
        else:
            span = np.where(age > 1, dt1, dt)
            accel = np.subtract(x2, x1)
            accel /= dt[:, None, None]
            accel -= (x1 - x0) / span[:, None, None]
            accel *= (2.0 / (span + dt))[:, None, None]
        if youngest < 2:
            accel[age <= 1] = 0.0
        accel += _GRAVITY_UP
        accel /= GRAVITY
        A = np.einsum("...k,...ki->...i", accel, tb[..., :3, :3])  # R^T f
        if self._mount_matrix is not None:
            A = (A[..., None, :] @ self._mount_matrix)[..., 0, :]  # R(m)^T R(q)^T f
        # W: rotvec(conj(q1 m) (q2 m)) / dt; the window's signs cancel (the rotvec takes the short way)
        if self._mount_sandwich is not None:
            rel = np.einsum("nij,...nj->...ni", self._mount_sandwich, rel)  # its scalar part is q1 . q2 still
        W = _rotvec(rel, step, (1.0 / dt)[:, None, None])
        if youngest < 1:
            W[age <= 0] = 0.0
        if self._feet is None:
            contact = np.zeros((b, 2))
        else:
            up = points[..., 1]  # (actors, foot, heel / toe) cm
            floor = np.minimum(old[1, :, cf], up.min(axis=(1, 2)), out=row[:, cf])
            np.subtract(up, floor[:, None, None], out=ramp[..., 0])  # heights above the floor
            moved = np.subtract(row[:, 3 * n : cx], old[1, :, 3 * n : cx]).reshape(b, 2, 2, 3)  # m in one frame
            np.sqrt(np.einsum("...i,...i->...", moved, moved), out=ramp[..., 1])
            if (dt == self.frame_time).all():
                np.subtract(self._ramp_hi, ramp, out=ramp)
                ramp *= self._ramp_gain
            else:  # the speed ramp over each row's own step
                ramp[..., 1] /= dt[:, None, None]
                np.subtract(self._ramp_hi_speed, ramp, out=ramp)
                ramp *= self._ramp_gain_speed
            np.maximum(ramp, 0.0, out=ramp)
            np.minimum(ramp, 1.0, out=ramp)
            contact = (ramp[..., 0] * ramp[..., 1]).max(axis=2)  # per foot, the better of heel and toe
        # the window moves on: the previous frame becomes the oldest (only its positions are read), this one the previous
        row[:, self._cdt] = dt
        np.minimum(age + 1.0, 2.0, out=row[:, self._cage])
        win[0, sel, : 3 * n] = old[1, :, : 3 * n]
        win[1, sel] = row
        return X, V, Q, A, W, contact


def _rotvec(q: np.ndarray, sign: np.ndarray, gain: float | np.ndarray = 1.0) -> np.ndarray:
    """``gain`` x :func:`quat_to_rotvec` of unit quaternions (..., 4) whose ``s`` has the sign ``sign`` (+-1, +1 for s = -0).

    The short way round without flipping ``q``: the angle from ``|s|``, the
    sign of ``s`` folded into the scale (``s = -0`` counts as positive, as in
    :func:`quat_canonical`). For ``|v| -> 0`` the scale ``2 atan2(|v|, |s|) / |v|``
    tends to 2 (the limit :func:`quat_to_rotvec` uses below 1e-12).
    """
    w = q[..., 0]
    v = q[..., 1:]
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    scale = np.arctan2(s, np.abs(w))
    scale /= np.maximum(s, 1e-300)
    scale *= sign
    out: np.ndarray = v * scale[..., None]
    out *= 2.0 * gain
    return out


def _grow(a: np.ndarray, axis: int) -> np.ndarray:
    """``a`` with one more zero entry along ``axis``."""
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, 1)
    return np.pad(a, pad)


class LiveBvh:
    """Calc -> BVH values by inverse kinematics onto ``skeleton`` (stateless, vectorised)."""

    def __init__(self, skeleton: Skeleton) -> None:
        self.skeleton = skeleton

    def push(self, calc: CalcData) -> np.ndarray:
        """(channels,) BVH values of the last frame of ``calc``."""
        out: np.ndarray = calc_to_motion(calc.slice(calc.n_frames - 1), self.skeleton)[0]
        return out

    def push_many(self, calc: CalcData) -> np.ndarray:
        """(frames, channels) BVH values of every row of ``calc`` (e.g. one per actor)."""
        return calc_to_motion(calc, self.skeleton)
