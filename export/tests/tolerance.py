"""How the tests compare floats: relative to the magnitude, failing on NaN and on shape mismatch.

Float results differ by a few ulp between CPU classes (AMX, AVX-512, AVX2 kernels block and fuse
differently), so an absolute tolerance such as 1e-6 on values near 7 fails on some CPU. Every
comparison states its tolerance relative to the largest magnitude of the expected values, or in
units of float32's epsilon where the claim is "equal up to rounding".
"""

import numpy as np

EPS32 = float(np.finfo(np.float32).eps)


def _array(x) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def rel_err(got, want, scale: float | None = None) -> float:
    """max |got - want| / scale (default max |want|); inf on a shape mismatch or a non-finite value."""
    got, want = _array(got), _array(want)
    if got.shape != want.shape or not (np.isfinite(got).all() and np.isfinite(want).all()):
        return float("inf")
    if got.size == 0:
        return 0.0
    if scale is None:
        scale = float(np.abs(want).max())
    return float(np.abs(got - want).max() / max(scale, 1e-30))


def assert_close(got, want, rel: float, what: str = "values", scale: float | None = None) -> None:
    """Fails unless shapes match, everything is finite and max |got - want| <= rel * scale.

    `scale` is the magnitude the error is relative to: max |want| unless given (give it where the
    expected values are zero but the computation's inputs are not).
    """
    g, w = _array(got), _array(want)
    assert g.shape == w.shape, f"{what}: shape {g.shape} != {w.shape}"
    assert np.isfinite(g).all(), f"{what}: {int((~np.isfinite(g)).sum())} non-finite values in the result"
    assert np.isfinite(w).all(), f"{what}: {int((~np.isfinite(w)).sum())} non-finite values expected"
    err = rel_err(g, w, scale)
    assert err <= rel, f"{what}: relative error {err:.2e} > {rel:.1e}"
