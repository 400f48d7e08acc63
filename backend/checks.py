"""The checks every scene value goes through: SceneError, and numbers, colours, choices and
matrices checked against what the kernels' single precision holds (docs/math.md section 10).
Each check takes the value's path, which its message names (`objects[2] (arm).radius: ...`)."""

from __future__ import annotations

import math

import numpy as np

# Every number of a scene stays within +-MAX_MAGNITUDE, and every length within
# [MIN_LENGTH, MAX_MAGNITUDE]: the kernels work in float32 (docs/math.md section 10), where a
# squared distance must stay finite and a marching step must not round to zero.
MAX_MAGNITUDE = 1e12
MIN_LENGTH = 1e-6


class SceneError(ValueError):
    """Invalid scene data. The message names the field and the offending value."""


def printable(text, limit: int = 80) -> str:
    """Text as messages show it: control characters (newlines, terminal escapes) escaped, and
    at most `limit` characters."""
    text = str(text)
    if text.isprintable() and len(text) <= limit:
        return text
    shown = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return shown if len(shown) <= limit else shown[:limit - 3] + "..."


def fmt_value(value) -> str:
    """A value as messages show it: floats exactly, arrays rounded, text printable."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=4, separator=", ")
    if isinstance(value, str):
        return repr(printable(value))
    return printable(repr(value))


def is_number(value) -> bool:
    """A real number, not a bool and not a string that looks like one."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_number(path: str, value) -> float:
    if not is_number(value):
        raise SceneError(f"{path}: expected a number, got {fmt_value(value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float64
        raise SceneError(f"{path}: must be at most {MAX_MAGNITUDE:g} in magnitude") from None
    if not math.isfinite(v):
        raise SceneError(f"{path}: must be a finite number, got {fmt_value(value)}")
    if abs(v) > MAX_MAGNITUDE:
        raise SceneError(f"{path}: must be at most {MAX_MAGNITUDE:g} in magnitude "
                         f"(the renderer works in single precision), got {fmt_value(v)}")
    return v


def check_positive(path: str, value) -> float:
    v = check_number(path, value)
    if v <= 0.0:
        raise SceneError(f"{path}: must be > 0, got {fmt_value(v)}")
    return v


def check_unit(path: str, value) -> float:
    """A number in [0, 1]."""
    v = check_number(path, value)
    if not 0.0 <= v <= 1.0:
        raise SceneError(f"{path}: must be between 0 and 1, got {fmt_value(v)}")
    return v


def check_flag(path: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise SceneError(f"{path}: expected true or false, got {fmt_value(value)}")
    return bool(value)


def check_rgb(path: str, value) -> tuple:
    """Three non-negative numbers (a linear colour, unbounded)."""
    try:
        if isinstance(value, (str, bytes)) or not all(is_number(c) for c in value):
            raise TypeError
        col = tuple(float(c) for c in value)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{path}: expected [r, g, b], got {fmt_value(value)}") from None
    if len(col) != 3 or not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in col):
        raise SceneError(f"{path}: expected 3 non-negative numbers of at most {MAX_MAGNITUDE:g}, got {fmt_value(col)}")
    return col


def check_length(path: str, value) -> float:
    """A positive length: at least MIN_LENGTH, at most MAX_MAGNITUDE."""
    v = check_positive(path, value)
    if v < MIN_LENGTH:
        raise SceneError(f"{path}: must be at least {MIN_LENGTH:g}, got {fmt_value(v)}")
    return v


def check_int(path: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)):
        raise SceneError(f"{path}: expected a whole number, got {fmt_value(value)}")
    if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
        raise SceneError(f"{path}: expected a whole number, got {fmt_value(value)}")
    v = int(value)
    if not lo <= v <= hi:
        raise SceneError(f"{path}: must be between {lo} and {hi}, got {v}")
    return v


def check_choice(path: str, value, choices) -> str:
    if value not in choices:
        raise SceneError(f"{path}: must be one of {', '.join(choices)}, got {fmt_value(value)}")
    return value


def all_numbers(value) -> bool:
    """Whether nested lists (or an array) hold only real numbers (no bools, no strings)."""
    kind = np.asarray(value, dtype=object if isinstance(value, (list, tuple)) else None).dtype.kind
    if kind in "iuf":
        return True
    if kind != "O":
        return False
    flat = np.asarray(value, dtype=object).ravel()
    return all(is_number(v) for v in flat)


def check_matrix4(path: str, value) -> np.ndarray:
    try:
        if not all_numbers(value):
            raise SceneError(f"{path}: expected 4 rows of 4 numbers")
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{path}: expected 4 rows of 4 numbers") from None
    if m.shape != (4, 4):
        raise SceneError(f"{path}: expected 4 rows of 4 numbers, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise SceneError(f"{path}: contains NaN or infinite values")
    if np.abs(m).max() > MAX_MAGNITUDE:
        raise SceneError(f"{path}: has an entry beyond {MAX_MAGNITUDE:g} (the renderer works in single precision)")
    return m


def orthonormalize(m: np.ndarray, path: str = "camera.matrix_world") -> np.ndarray:
    """Rigid part of a 4x4 transform (Blender ignores a camera's scale and shear)."""
    rot = m[:3, :3]
    if abs(np.linalg.det(rot)) < 1e-12 or np.min(np.linalg.norm(rot, axis=0)) < 1e-9:
        raise SceneError(f"{path}: the rotation part is singular (zero scale on some axis)")
    # Gram-Schmidt in Blender's priority: keep -Z (view axis) and +Y (up) as far as possible.
    z = rot[:, 2] / np.linalg.norm(rot[:, 2])
    y = rot[:, 1] - z * np.dot(z, rot[:, 1])
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise SceneError(f"{path}: the Y and Z axes are parallel")
    y /= ny
    x = np.cross(y, z)
    if np.dot(x, rot[:, 0]) < 0.0:  # mirrored camera: keep a right-handed frame
        x = -x
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2] = x, y, z
    out[:3, 3] = m[:3, 3]
    return out
