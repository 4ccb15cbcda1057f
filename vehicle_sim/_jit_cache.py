"""Numba's on-disk cache for the physics kernel, invalidated by any kernel source change.

numba keys a cached function on its own source file only, but the kernel's entry points
(`stepper.run_single`, ...) inline code from several modules: an edit to `dynamics.py`
alone would silently keep the old compiled physics. The locators below stamp every
kernel function with a hash of all kernel modules instead. Import this module before
any `@njit(cache=True)` in those modules.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from numba.core import caching

KERNEL_MODULES = ("_tuples", "dynamics", "motors", "autopilot", "stepper")
_DIR = Path(__file__).resolve().parent


def kernel_source_hash() -> str:
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        h.update((_DIR / f"{name}.py").read_bytes())
    return h.hexdigest()


def _is_kernel_file(py_file: str) -> bool:
    path = Path(py_file).resolve()
    return path.parent == _DIR and path.stem in KERNEL_MODULES


class _KernelStampMixin:
    @classmethod
    def from_function(cls, py_func, py_file):
        if not _is_kernel_file(py_file):
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):
        return kernel_source_hash()


def _install() -> None:
    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    if getattr(impl, "_flypend_kernel_locators", False):
        return
    bases = [
        getattr(caching, name, None) or getattr(caching, f"_{name}")
        for name in ("InTreeCacheLocator", "UserWideCacheLocator")
    ]
    locators = [
        type(f"Kernel{base.__name__.lstrip('_')}", (_KernelStampMixin, base), {}) for base in bases
    ]
    impl._locator_classes = [*locators, *impl._locator_classes]
    impl._flypend_kernel_locators = True


_install()
