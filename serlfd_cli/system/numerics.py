"""Which kernels a run's numbers come from: ``portable`` (the default) or ``native``.

``portable`` pins every numeric library to code paths that any x86-64 CPU with AVX2 and FMA runs
the same way, so that one seed gives the same bits on an Intel Xeon with AVX-512 and AMX and on an
AMD EPYC with AVX2 only (one torch thread per run, the same library versions). ``native`` lets each
library take the CPU's fastest kernels, and is what bf16 needs (the CPU's own matrix units).

Each library reads its setting once, when it loads, so the settings are environment variables set
when ``serlfd_cli`` is imported, before numpy, torch or numba (``apply``, first thing in the
package's ``__init__``). Every entry point imports the package first: the CLI, scripts, the
tests' conftest, and a grid's workers (spawned processes and Ray tasks inherit the environment
and import the package again). The mode comes from ``$SERLFD_NUMERICS`` (``serlfd --numerics
native ...`` sets it and starts the command again); ``record()`` says what was in force, for a
ledger entry. ``results/numerics/README.md`` has the measured table of which knob moves which bits.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

MODES = ("portable", "native")
MODE_ENV = "SERLFD_NUMERICS"
# What portable mode set in this process tree, so that a native child can take it out again.
SET_ENV = "SERLFD_NUMERICS_SET"
# Every CPU of the portable contract has these (``/proc/cpuinfo`` flags).
REQUIRED_FLAGS = ("avx2", "fma")
# The flags a ledger entry records: those that pick kernels in one library or another.
RECORDED_FLAGS = ("avx2", "fma", "f16c", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")

PORTABLE: dict[str, str] = {
    # torch's own vectorised kernels (elementwise, reductions, fused Adam): 256-bit everywhere.
    "ATEN_CPU_CAPABILITY": "avx2",
    # oneMKL's GEMMs, which it picks by vendor and model: its conditional numerical
    # reproducibility on the AVX2 branch, strict (the same bits whatever the threads). Its
    # documentation promises that branch on Intel CPUs with AVX2; on an AMD CPU oneMKL runs its
    # AUTO branch under the same rules, which measures equal to its AVX2 kernels here. The one
    # branch promised on every vendor's CPU, COMPATIBLE (SSE2), measured 1.9x slower GEMMs and
    # gives a row other bits in another batch, which the SE-Net's utility cache relies on
    # (results/numerics/README.md).
    "MKL_CBWR": "AVX2,STRICT",
    # oneDNN's convolutions (Pacman's networks): its AVX2 JIT kernels, never AVX-512 or AMX.
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "DNNL_MAX_CPU_ISA": "AVX2",
    # numba's compiled replay kernels (and their on-disk cache): code for Haswell's ISA.
    "NUMBA_CPU_NAME": "haswell",
    # numpy's SIMD dispatch: nothing past x86-64-v3 (AVX2, FMA).
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    # OpenBLAS (numpy's and scipy's BLAS): its Haswell kernels.
    "OPENBLAS_CORETYPE": "Haswell",
}
# Libraries that read the settings above when they load; once one is loaded, a change is too late.
READERS = ("numpy", "torch", "numba", "scipy")


def mode(environ=os.environ) -> str:
    """The mode asked for: ``$SERLFD_NUMERICS``, portable when unset."""
    return environ.get(MODE_ENV, "").strip().lower() or "portable"


def check_mode(value: str, field: str = "--numerics") -> str:
    from serlfd_cli.errors import check_choice

    return check_choice(value.strip().lower(), MODES, "numerics mode", field=field)


def apply(environ: os._Environ | dict[str, str] = os.environ) -> str:
    """Set (portable) or clear (native) the libraries' settings; returns the mode. An unknown
    ``$SERLFD_NUMERICS`` is left for ``check`` to refuse, with nothing set."""
    global _late
    wanted = mode(environ)
    if wanted == "portable":
        late = any(environ.get(k) != v for k, v in PORTABLE.items())
        if late and environ is os.environ:  # (another mapping is a child's environment)
            _late = [f"{name} loaded first" for name in READERS if name in sys.modules]
        mine = [k for k, v in PORTABLE.items() if environ.get(k) in (None, v)]
        environ.update(PORTABLE)
        environ[SET_ENV] = ",".join(sorted(set(mine) | _set_here(environ)))
    elif wanted == "native":
        for key in _set_here(environ):  # inherited from a portable parent
            if environ.get(key) == PORTABLE.get(key):
                del environ[key]
        environ.pop(SET_ENV, None)
    return wanted


def _set_here(environ) -> set[str]:
    return {k for k in environ.get(SET_ENV, "").split(",") if k in PORTABLE}


# A test (or a user checking a guard) can pretend to be another CPU: a space-separated list of
# /proc/cpuinfo flags.
CPU_FLAGS_ENV = "SERLFD_CPU_FLAGS"


def cpu_flags() -> set[str]:
    """The CPU's feature flags (``/proc/cpuinfo``), or ``$SERLFD_CPU_FLAGS`` when set."""
    forced = os.environ.get(CPU_FLAGS_ENV)
    if forced is not None:
        return set(forced.split())
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def cpu_model() -> tuple[str, str]:
    """(vendor, model name) from ``/proc/cpuinfo``; the platform's words where it is absent."""
    vendor, model = "", platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "vendor_id" and not vendor:
                vendor = value.strip()
            elif key.strip() == "model name":
                model = value.strip()
                break
    except OSError:
        pass
    return vendor, model


def effective() -> list[str]:
    """The portable settings not in force: set after the library that reads them had loaded
    (empty in native mode, and when everything was set in time)."""
    if mode() != "portable":
        return []
    late = [k for k, v in PORTABLE.items() if os.environ.get(k) != v]
    return late + _late


def check(precision: str = "fp32") -> None:
    """Refuse, in one line, what the mode cannot promise: an unknown mode, a CPU without AVX2
    or FMA, bf16 (which needs the CPU's own matrix units), settings that came too late."""
    from serlfd_cli.errors import SerlfdError

    wanted = check_mode(mode(), field=MODE_ENV)
    if wanted == "native":
        return
    missing = [f for f in REQUIRED_FLAGS if f not in cpu_flags()]
    if missing:
        raise SerlfdError(
            f"portable numerics need a CPU with AVX2 and FMA; this one lacks {', '.join(missing)}: "
            "run with --numerics native (or SERLFD_NUMERICS=native)",
            field="--numerics",
        )
    if precision == "bf16":
        raise SerlfdError(
            "bf16 runs on the CPU's own matrix units, which portable numerics leave out: "
            "run with --numerics native (or SERLFD_NUMERICS=native)",
            field="train.precision",
        )
    late = effective()
    if late:
        raise SerlfdError(
            f"portable numerics came too late ({', '.join(late)}): import serlfd_cli before "
            "numpy and torch, or set SERLFD_NUMERICS=native",
            field=MODE_ENV,
        )


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def mkl_version() -> str | None:
    """oneMKL's version as torch was built with it (``torch.__config__.show()``)."""
    import torch

    for line in torch.__config__.show().splitlines():
        if "Math Kernel Library Version" in line:
            return line.split("Version", 1)[1].split("Product")[0].strip(" -")
    return None


def record(threads: int | None = None) -> dict[str, Any]:
    """Where a run's numbers came from: the CPU, the flags that pick kernels, the mode and its
    settings, the thread count and the libraries' versions (a ledger entry's ``machine``)."""
    import torch

    vendor, model = cpu_model()
    flags = cpu_flags()
    return {
        "cpu_vendor": vendor,
        "cpu_model": model,
        "isa": [f for f in RECORDED_FLAGS if f in flags],
        "numerics": mode(),
        "settings": {k: os.environ[k] for k in PORTABLE if k in os.environ},
        "torch_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": threads if threads is not None else torch.get_num_threads(),
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "mkl": mkl_version(),
            "numpy": _version("numpy"),
            "numba": _version("numba"),
            "pybullet": _version("pybullet"),
            "gymnasium": _version("gymnasium"),
        },
    }


def summary(rec: dict[str, Any] | None) -> str:
    """One short phrase for a machine record: ``AMD EPYC (avx2 fma), portable, 1 thread``."""
    if not rec:
        return "machine not recorded (native mode)"
    isa = " ".join(f for f in rec.get("isa", []) if f != "f16c")
    threads = rec.get("threads")
    return (
        f"{rec.get('cpu_model') or rec.get('cpu_vendor') or '?'} ({isa}), "
        f"{rec.get('numerics', '?')}, {threads} thread{'s' if threads != 1 else ''}"
    )


def differences(a: dict[str, Any] | None, b: dict[str, Any] | None) -> list[str]:
    """What differs between two machine records, as ``field: a -> b``."""
    flat_a, flat_b = _flatten(a or {}), _flatten(b or {})
    return [
        f"{k}: {flat_a.get(k, '<none>')} -> {flat_b.get(k, '<none>')}"
        for k in sorted(set(flat_a) | set(flat_b))
        if flat_a.get(k) != flat_b.get(k)
    ]


def _flatten(rec: dict[str, Any], prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in rec.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value if isinstance(value, str) else json.dumps(value)
    return out


_late: list[str] = []  # the readers already loaded when ``apply`` had to change a setting
