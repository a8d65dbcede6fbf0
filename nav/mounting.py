"""Where a device sits on the vessel: one reader of the trial's mounting metadata, one default.

The dataset metadata ``seatrial.dataset`` carries, per device, ::

    "mounting": {"dvl": {"lever_arm_m": [x, y, z], "misalignment_deg": [roll, pitch, yaw]}, ...}

``lever_arm_m`` runs from the reference point (the IMU) to the device, in b
(FRD), m; ``misalignment_deg`` is the roll, pitch and yaw of the device frame
relative to b (ZYX, :mod:`nav.rotations`), so ``C_bd = euler_zyx_to_dcm(*misalignment_rad)``.

A mounting given is used exactly as given, zeros included (a DVL aligned with
the keel at the IMU is a real mounting). A device without a mounting gets
:data:`DEFAULT`: zero lever arm and zero misalignment (the device at the
reference point, its axes along the body's), the same for every method, and
the command line says so once (:func:`missing_warning`). Nothing else is
assumed: in particular not the paper's 2.6 deg DVL yaw, which was that ship's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nav.rotations import euler_zyx_to_dcm


@dataclass(frozen=True)
class Mounting:
    """A device's mounting.

    lever_arm_b : (3,) m, reference point (IMU) to the device, in b (FRD)
    misalignment_rad : (3,) rad, roll, pitch, yaw of the device frame relative to b
    given : True when the trial's metadata gives it, False for :data:`DEFAULT`
    """

    lever_arm_b: np.ndarray
    misalignment_rad: np.ndarray
    given: bool

    @property
    def C_b_device(self) -> np.ndarray:
        """(3, 3) DCM mapping device-frame vectors into b."""
        return euler_zyx_to_dcm(*self.misalignment_rad)


#: what a device without a mounting is taken as (stated in :func:`missing_warning`)
DEFAULT_LEVER_ARM_M = (0.0, 0.0, 0.0)
DEFAULT_MISALIGNMENT_DEG = (0.0, 0.0, 0.0)


class MountingError(ValueError):
    """A mounting in the metadata that cannot be read (not three numbers, not finite)."""


def _vector(mount: dict, key: str, device: str, default) -> np.ndarray:
    value = mount.get(key)
    if value is None:
        return np.asarray(default, dtype=float)
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MountingError(f"mounting of {device!r}: {key} must be three numbers, not {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise MountingError(f"mounting of {device!r}: {key} must be three finite numbers, not {value!r}")
    return v


def device_mounting(trial_or_mounting, device: str) -> Mounting:
    """The mounting of ``device`` from a trial (``trial.mounting``) or its mounting dict; :data:`DEFAULT` if absent.

    A device whose entry names neither ``lever_arm_m`` nor ``misalignment_deg``
    is absent; one that names only one of them gets the default for the other.
    """
    mounting = getattr(trial_or_mounting, "mounting", trial_or_mounting) or {}
    m = mounting.get(device)
    if not isinstance(m, dict) or ("lever_arm_m" not in m and "misalignment_deg" not in m):
        return Mounting(np.asarray(DEFAULT_LEVER_ARM_M, float), np.deg2rad(np.asarray(DEFAULT_MISALIGNMENT_DEG, float)),
                        False)
    lever = _vector(m, "lever_arm_m", device, DEFAULT_LEVER_ARM_M)
    mis = _vector(m, "misalignment_deg", device, DEFAULT_MISALIGNMENT_DEG) * (np.pi / 180.0)
    return Mounting(lever, mis, True)


def missing(trial_or_mounting, devices=("gnss", "dvl")) -> list[str]:
    """The devices among ``devices`` whose mounting the trial does not give."""
    return [d for d in devices if not device_mounting(trial_or_mounting, d).given]


def missing_warning(devices: list[str]) -> str | None:
    """The one line that says what is assumed for devices without a mounting (None if there are none)."""
    if not devices:
        return None
    return (f"the dataset gives no mounting (lever arm, misalignment) for {' and '.join(devices)}: assumed at the "
            f"IMU with its axes along the body's (lever arm {list(DEFAULT_LEVER_ARM_M)} m, misalignment "
            f"{list(DEFAULT_MISALIGNMENT_DEG)} deg) by every method; put it in the trial config or the import's "
            "dataset.json")


__all__ = ["DEFAULT_LEVER_ARM_M", "DEFAULT_MISALIGNMENT_DEG", "Mounting", "MountingError", "device_mounting",
           "missing", "missing_warning"]
