"""One simulated physical world's systematic errors, drawn once from a seed.

A real cell is wrong in ways that repeat: its ToF camera reads every depth a few millimetres long and a
fraction of a percent stretched, its depth and colour sensors are registered a little off, its arm's
links are not quite the lengths in the controller's model, its tools are not where their drawings say,
and its printed calibration board is not quite the size or as flat as the file it was printed from.
``SimErrors`` holds one such world, drawn from ``error_seed``, so that the calibration wizard and a job
given the same seed meet the same world. ``SimErrors.ideal()`` is the world with none of them (only the
sensors' zero-mean noise), which is the simulator as it was before these errors existed.

Each error, its range and the source of the figure: ``docs/simulator.md``. Units mm and rad; a transform
``T_a_b`` maps b into a.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

ErrorsKind = Literal["ideal", "realistic"]

# -- ranges of the realistic draw (documented with their sources in docs/simulator.md) ----------------------
TOF_OFFSET_MM = 5.0                      # constant range offset, uniform in ±this
TOF_SCALE = 0.01                         # range scale error, uniform in ±this (the datasheet's "< 1 %")
TOF_WIGGLE_AMPLITUDE_MM = (1.0, 2.0)     # periodic range error, amplitude uniform in this
TOF_WIGGLE_PERIOD_MM = (250.0, 450.0)    # its period in range, uniform in this
TOF_MULTIPATH_MM = (0.5, 1.5)            # extra range in concave corners (a lower bar under an upper one)
REGISTRATION_MM = 0.5                    # ToF-to-colour extrinsic error, translation up to this
REGISTRATION_DEG = 0.1                   # ... and rotation up to this
DH_LENGTH_SIGMA_MM = 0.15                # each DH a and d, normal σ
DH_ANGLE_SIGMA_RAD = 1.5e-4              # each DH alpha and joint zero offset, normal σ
REPEATABILITY_SIGMA_MM = 0.014           # per axis and move: ISO 9283 RP ±0.05 mm ≈ 3.6 σ
GUN_TCP_MM = (0.5, 2.0)                  # the gun's TCP off its drawing: translation magnitude in this
GUN_TCP_DEG = (0.2, 1.0)                 # ... and rotation magnitude in this
PROBE_TIP_MM = (0.05, 0.2)               # the probe tip off its drawing, translation magnitude in this
BOARD_SCALE = 0.002                      # print scale error, uniform in ±this
BOARD_BOW_MM = (0.1, 0.5)                # the sheet's bow (centre above its edges), magnitude in this
BOARD_PRINT_JITTER_MM = 0.05             # each printed corner off the ideal grid, normal σ per axis
CONTACT_OVERSHOOT_MM = (0.15, 0.35)      # a force-threshold stop ends this far past first contact
CONTACT_LATENCY_S = 0.004                # ... plus the distance run while the controller notices (2 cycles)


@dataclass(frozen=True)
class DepthErrors:
    """What the ToF sensor adds to every range it measures (along each pixel's ray, mm):
    ``offset_mm + scale * r + wiggle_amplitude_mm * sin(2π r / wiggle_period_mm + wiggle_phase_rad)``,
    plus up to ``multipath_mm`` in concave corners."""

    offset_mm: float = 0.0
    scale: float = 0.0
    wiggle_amplitude_mm: float = 0.0
    wiggle_period_mm: float = 300.0
    wiggle_phase_rad: float = 0.0
    multipath_mm: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.offset_mm == 0 and self.scale == 0 and self.wiggle_amplitude_mm == 0 and self.multipath_mm == 0

    def range_error_mm(self, range_mm: NDArray[np.floating[Any]] | float) -> NDArray[np.floating[Any]]:
        """The systematic error (mm) at true range ``range_mm`` (without multipath, which depends on the
        scene): what a flat target straight ahead reads too long by.

        Evaluated in float64, except for a float32 array, which stays float32: the ToF model's whole
        frames, where a float32 phase is good to ~1e-5 mm of wiggle and a float64 sine costs ~8x more."""
        r = np.asarray(range_mm)
        if r.dtype != np.float32:
            r = r.astype(np.float64)
        return np.asarray(self.offset_mm + self.scale * r + self.wiggle_amplitude_mm
                          * np.sin(2 * np.pi * r / self.wiggle_period_mm + self.wiggle_phase_rad))


def _rigid(translation_mm: tuple[float, float, float], rotvec_rad: tuple[float, float, float]) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec_rad).as_matrix()
    T[:3, 3] = translation_mm
    return T


_ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SimErrors:
    """One world's systematic errors. Vectors are tuples so the draw is immutable and prints as itself.

    Fields:
        kind, seed: how it was drawn (``seed`` is None for ``ideal``).
        depth: the ToF range errors.
        registration_mm, registration_rotvec_rad: ``T_registered_tof``, the rigid error of the depth-to-
            colour registration: where the ToF sensor really is, in the frame the factory calibration puts
            it (so a point the ToF measures lands at ``T_registered_tof @ p`` in the colour camera frame
            when registered).
        dh_delta_a_mm, dh_delta_d_mm, dh_delta_alpha_rad, dh_delta_theta_rad: (6,) each: the true arm's DH
            table minus the nominal UR10e's.
        repeatability_sigma_mm: σ per axis of the true flange's scatter about its kinematic pose, per move.
        gun_tcp_mm, gun_tcp_rotvec_rad: ``T_drawing_true`` of the gun's TCP (the true TCP in the drawing's).
        probe_tip_mm: the true probe tip in the drawing's tip frame (mm).
        board_scale: the printed board is ``1 + board_scale`` times its file's size.
        board_bow_mm: the sheet's centre stands this far above its edges (board +z), mm; may be negative.
        board_print_jitter_mm: σ per axis of each printed corner's offset from the ideal grid.
        board_optics_realistic: render the board through a real colour camera's optics (Bayer mosaic,
            wider blur, shot noise, uneven light) rather than the ideal one.
        contact_overshoot_mm: a force-threshold stop rests this far past first contact (the compliance
            at the force threshold), plus ``contact_latency_s`` times the speed.
        contact_noise_mm: σ of where a contact stop rests, along the move.
    """

    kind: ErrorsKind = "ideal"
    seed: int | None = None
    depth: DepthErrors = field(default_factory=DepthErrors)
    registration_mm: tuple[float, float, float] = _ZERO3
    registration_rotvec_rad: tuple[float, float, float] = _ZERO3
    dh_delta_a_mm: tuple[float, ...] = (0.0,) * 6
    dh_delta_d_mm: tuple[float, ...] = (0.0,) * 6
    dh_delta_alpha_rad: tuple[float, ...] = (0.0,) * 6
    dh_delta_theta_rad: tuple[float, ...] = (0.0,) * 6
    repeatability_sigma_mm: float = 0.0
    gun_tcp_mm: tuple[float, float, float] = _ZERO3
    gun_tcp_rotvec_rad: tuple[float, float, float] = _ZERO3
    probe_tip_mm: tuple[float, float, float] = _ZERO3
    board_scale: float = 0.0
    board_bow_mm: float = 0.0
    board_print_jitter_mm: float = 0.0
    board_optics_realistic: bool = False
    contact_overshoot_mm: float = 0.0
    contact_latency_s: float = 0.0
    contact_noise_mm: float = 0.02

    @classmethod
    def ideal(cls) -> SimErrors:
        """No systematic error anywhere: today's simulator."""
        return cls()

    @classmethod
    def realistic(cls, seed: int) -> SimErrors:
        """One plausible physical cell, drawn deterministically from ``seed`` (ranges: module constants)."""
        rng = np.random.default_rng([0x5E1, int(seed)])

        def uniform(lo_hi: tuple[float, float]) -> float:
            return float(rng.uniform(*lo_hi))

        def direction() -> NDArray[np.float64]:
            v = rng.normal(size=3)
            return np.asarray(v / np.linalg.norm(v))

        def vec(d: NDArray[np.float64], magnitude: float) -> tuple[float, float, float]:
            x, y, z = (float(c) for c in d * magnitude)
            return (x, y, z)

        def six(sigma: float) -> tuple[float, ...]:
            return tuple(float(x) for x in rng.normal(0.0, sigma, 6))

        depth = DepthErrors(
            offset_mm=uniform((-TOF_OFFSET_MM, TOF_OFFSET_MM)), scale=uniform((-TOF_SCALE, TOF_SCALE)),
            wiggle_amplitude_mm=uniform(TOF_WIGGLE_AMPLITUDE_MM), wiggle_period_mm=uniform(TOF_WIGGLE_PERIOD_MM),
            wiggle_phase_rad=uniform((0.0, 2 * np.pi)), multipath_mm=uniform(TOF_MULTIPATH_MM))
        return cls(
            kind="realistic", seed=int(seed), depth=depth,
            registration_mm=vec(direction(), uniform((0.0, REGISTRATION_MM))),
            registration_rotvec_rad=vec(direction(), np.radians(uniform((0.0, REGISTRATION_DEG)))),
            dh_delta_a_mm=six(DH_LENGTH_SIGMA_MM), dh_delta_d_mm=six(DH_LENGTH_SIGMA_MM),
            dh_delta_alpha_rad=six(DH_ANGLE_SIGMA_RAD), dh_delta_theta_rad=six(DH_ANGLE_SIGMA_RAD),
            repeatability_sigma_mm=REPEATABILITY_SIGMA_MM,
            gun_tcp_mm=vec(direction(), uniform(GUN_TCP_MM)),
            gun_tcp_rotvec_rad=vec(direction(), np.radians(uniform(GUN_TCP_DEG))),
            probe_tip_mm=vec(direction(), uniform(PROBE_TIP_MM)),
            board_scale=uniform((-BOARD_SCALE, BOARD_SCALE)),
            board_bow_mm=float(rng.choice([-1.0, 1.0])) * uniform(BOARD_BOW_MM),
            board_print_jitter_mm=BOARD_PRINT_JITTER_MM, board_optics_realistic=True,
            contact_overshoot_mm=uniform(CONTACT_OVERSHOOT_MM), contact_latency_s=CONTACT_LATENCY_S,
        )

    @classmethod
    def of(cls, kind: ErrorsKind, seed: int) -> SimErrors:
        """``[sim] errors`` and ``error_seed`` as a world."""
        return cls.realistic(seed) if kind == "realistic" else cls.ideal()

    # -- the draws as transforms ---------------------------------------------------------------------------
    @property
    def T_registered_tof(self) -> NDArray[np.float64]:
        """Where the ToF sensor really is in the frame its registration assumes (4x4, mm)."""
        return _rigid(self.registration_mm, self.registration_rotvec_rad)

    @property
    def T_gun_drawing_true(self) -> NDArray[np.float64]:
        """The gun's true TCP in its drawing's TCP frame (4x4, mm)."""
        return _rigid(self.gun_tcp_mm, self.gun_tcp_rotvec_rad)

    @property
    def T_probe_drawing_true(self) -> NDArray[np.float64]:
        """The probe's true tip in its drawing's tip frame (4x4, mm; a tip has no orientation error)."""
        return _rigid(self.probe_tip_mm, _ZERO3)

    @property
    def has_kinematic_error(self) -> bool:
        return any(any(v) for v in (self.dh_delta_a_mm, self.dh_delta_d_mm, self.dh_delta_alpha_rad,
                                    self.dh_delta_theta_rad))

    def summary(self) -> dict[str, Any]:
        """The draw as plain JSON data (for a run's or a benchmark's record)."""
        return asdict(self)
