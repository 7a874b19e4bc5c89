"""The solver's vectorised steps against straightforward per-module references, on seeded random input.

* :meth:`ModuleFusion.update` picks each module's kind of update (6D, 9D, 9D gated, none) for all modules at once
  and writes the quaternions and counters after the loop; the reference updates its own VQF filters one module at a
  time, as the textbook loop does;
* :meth:`BodySolver._read` copies a packet's records field by field in one call each; the reference copies them
  record by record (unknown modules counted, a module twice in a packet: its last record).

Both must agree bit for bit: quaternions, counters, rows, presence.
"""

from __future__ import annotations

import numpy as np
import pytest
from vqf import VQF

from axisbridge.kinematics.axes import GRAVITY
from axisbridge.kinematics.rotations import quat_conj, quat_mul, quat_rotate
from axisbridge.protocols.sensor_packet import SensorPacket, SensorRecord
from axisbridge.solver import fusion as fusion_module
from axisbridge.solver.body import BodySolver
from axisbridge.solver.fusion import EARTH_TO_BVH, ModuleFusion

N = 17
DT = 1.0 / 120.0
UP = np.array([0.0, 0.0, 1.0])


class _ReferenceFusion:
    """ModuleFusion.update written module by module: one VQF filter each, the gate tested per module."""

    def __init__(self, tau_mag: np.ndarray, gate_deg: np.ndarray) -> None:
        self.filters = [VQF(DT, tauAcc=0.3, tauMag=float(t)) for t in tau_mag]
        for f in self.filters:
            f.setRestBiasEstEnabled(False)
        self.gate_cos = [float(np.cos(np.radians(min(g, 180.0)))) if np.isfinite(g) else -2.0 for g in gate_deg]
        self.quats = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
        self.nine_d = [False] * N
        self.mag_fused = [0] * N
        self.up_ref: np.ndarray | None = None
        self.near_at = [0] * N
        self.samples = 0
        self.gated_updates = 0  # 9D updates the gate turned into 6D ones
        self.expired_updates = 0  # 9D updates off the calibration's vertical after the gate's gap

    def set_attitude(self, q_bvh: np.ndarray) -> None:
        self.up_ref = quat_rotate(quat_conj(quat_mul(quat_conj(EARTH_TO_BVH), q_bvh)), UP)
        self.near_at = [self.samples] * N

    def update(self, gyro: np.ndarray, accel_g: np.ndarray, mag: np.ndarray, present: np.ndarray) -> np.ndarray:
        gated = [False] * N
        expired = [False] * N
        if self.up_ref is not None:
            up = quat_rotate(quat_conj(self.quats), UP)
            dots = np.einsum("ij,ij->i", up, self.up_ref)
            for k in range(N):
                if self.gate_cos[k] > -2.0:
                    if dots[k] > self.gate_cos[k]:
                        self.near_at[k] = self.samples
                    far = not dots[k] > self.gate_cos[k]
                    gated[k] = far and self.samples - self.near_at[k] < fusion_module.MAG_GATE_GAP_S / DT
                    expired[k] = far and not gated[k]
        for k, f in enumerate(self.filters):
            if not present[k]:
                continue
            g, a = np.array(gyro[k]), np.array(accel_g[k]) * GRAVITY
            if np.all(np.isfinite(mag[k])):
                f.update(g, a, np.zeros(3) if gated[k] else np.array(mag[k]))
                self.mag_fused[k] += 0 if gated[k] else 1
                self.gated_updates += gated[k]
                self.expired_updates += expired[k]
                self.quats[k] = f.getQuat9D()
                self.nine_d[k] = True
            else:
                f.update(g, a)
                self.quats[k] = f.getQuat6D()
                self.nine_d[k] = False
        self.samples += 1
        return quat_mul(EARTH_TO_BVH, self.quats)


@pytest.mark.parametrize(("seed", "gap_s"), [(0, None), (1, None), (2, 0.1), (3, 0.1)])
def test_fusion_update_is_the_per_module_loop(seed: int, gap_s: float | None, monkeypatch: pytest.MonkeyPatch) -> None:
    if gap_s is not None:  # a gap the run outlasts: gated modules fuse their magnetometer again
        monkeypatch.setattr(fusion_module, "MAG_GATE_GAP_S", gap_s)
    rng = np.random.default_rng(seed)
    tau = rng.choice([9.0, 18.0, 20.0], N)
    gate = np.where(rng.random(N) < 0.5, 10.0, np.inf)
    fusion = ModuleFusion(N, DT, use_mag=True, tau_mag=tau, mag_gate_deg=gate)
    ref = _ReferenceFusion(tau, gate)
    field = np.array([20.0, 0.0, -40.0])
    for i in range(400):
        gyro = rng.standard_normal((N, 3)) * rng.choice([0.05, 2.0])
        accel = np.array([0.0, 0.0, 1.0]) + rng.standard_normal((N, 3)) * 0.05
        mag = field + rng.standard_normal((N, 3))
        mag[rng.random(N) < 0.2] = np.nan  # modules without a magnetometer sample: 6D
        present = rng.random(N) < 0.9  # modules missing from the packet keep their orientation
        if i == 150:  # the calibration attitude: the gate applies from here
            fusion.set_attitude(fusion.quats())
            ref.set_attitude(quat_mul(EARTH_TO_BVH, ref.quats))
        got = fusion.update(gyro, accel, mag, present=present)
        want = ref.update(gyro, accel, mag, present)
        assert np.array_equal(got, want), f"sample {i}"
        assert fusion.nine_d.tolist() == ref.nine_d
        assert fusion.mag_fused.tolist() == ref.mag_fused
    assert 0 < sum(ref.mag_fused) < 400 * N
    assert ref.gated_updates > 0  # the gate closed on some updates ...
    if gap_s is not None:
        assert ref.expired_updates > 0  # ... and reopened after its gap


def _read_reference(solver: BodySolver, packet: SensorPacket, state: dict[str, np.ndarray]) -> tuple[np.ndarray, int]:
    """Record by record into copies of the solver's rows: the presence mask and the unknown modules."""
    present = np.zeros(N, dtype=bool)
    unknown = 0
    for r in packet.records:
        k = solver._slot.get(r.module_id)
        if k is None:
            unknown += 1
            continue
        state["accel"][k] = r.accel
        state["gyro"][k] = r.gyro
        state["mag"][k] = np.nan if r.mag is None else r.mag
        present[k] = True
    return present, unknown


@pytest.mark.parametrize("seed", range(4))
def test_read_is_the_record_by_record_copy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    solver = BodySolver()
    ids = solver.module_ids.tolist()
    state = {"accel": solver._accel.copy(), "gyro": solver._gyro.copy(), "mag": solver._mag.copy()}
    unknown = 0
    for i in range(60):
        chosen = [m for m in ids if rng.random() < 0.85]
        if rng.random() < 0.3:
            chosen += [int(rng.choice(ids))]  # a module twice: its last record counts
        if rng.random() < 0.3:
            chosen += [250]  # a module id the suit does not have
        order = rng.permutation(len(chosen))
        records = [
            SensorRecord(chosen[j], rng.standard_normal(3), rng.standard_normal(3), None if rng.random() < 0.3 else rng.standard_normal(3))
            for j in order
        ]
        packet = SensorPacket(1, 0, i, i * 8333, records)
        want, n_unknown = _read_reference(solver, packet, state)
        unknown += n_unknown
        got = solver._read(packet)
        assert got.tolist() == want.tolist(), f"packet {i}"
        for name in ("accel", "gyro", "mag"):
            assert np.array_equal(getattr(solver, f"_{name}"), state[name], equal_nan=True), f"packet {i}: {name}"
        assert solver.counters["unknown_modules"] == unknown
    assert unknown > 0
