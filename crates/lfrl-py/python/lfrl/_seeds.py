"""Seeds from Python, checked: the simulator takes integers in [0, 2**64)."""

import numbers


def checked_seed(seed, what="seed"):
    """``seed`` as an int, or None; a clear error for anything the simulator cannot take."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"{what} must be an int or None, got {type(seed).__name__} {seed!r}")
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"{what} must be in [0, 2**64), got {seed}")
    return seed
