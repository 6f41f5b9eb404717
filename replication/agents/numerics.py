"""The numerical environment of this process: which kernels compute the floating point.

Training's bits depend on the processor through three libraries, each of which picks its
kernels for the processor it runs on (docs/assumptions.md A-30):

- **MKL** (inside torch: the matrix products of the TD update). On an Intel processor with
  AVX-512 it takes its AVX-512 paths, on AMD processors (with or without AVX-512) and on
  AVX2-only processors its AVX2 paths; ``MKL_CBWR`` (conditional numerical reproducibility)
  selects a fixed path, ``MKL_ENABLE_INSTRUCTIONS`` caps it.
- **ATen's vectorised kernels** (torch's own: sums, norms, the fused Adam step), by
  ``torch.backends.cpu.get_cpu_capability()``; ``ATEN_CPU_CAPABILITY`` selects one.
- **OpenBLAS** (inside numpy: the greedy policy's float32 matrix products while training),
  by its core type (``SkylakeX`` on AVX-512, ``Haswell`` / ``Zen`` on AVX2);
  ``OPENBLAS_CORETYPE`` selects one.

Every one of these is chosen when the library loads, so the variables must be in the
environment before the process imports torch or numpy: :data:`AVX2_FAMILY` is the set
that makes any x86-64 processor with AVX2 compute as an AVX2-only one does (CI runs the
processor-sensitive tests under it on every machine, ``.ci/run``).

:func:`fingerprint` runs the kernels training uses on fixed inputs and hashes their bits:
two processes with the same fingerprint compute training's floating point alike (the
fixture of ``tests/test_agents.py`` is keyed by it); :func:`environment` describes the
process in words for provenance and messages. Nothing here runs at import time.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import re
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["AVX2_FAMILY", "NUMERIC_VARIABLES", "environment", "fingerprint", "describe",
           "like_committed_runs", "scope_note", "retrain_hint", "processor", "torch_fingerprint",
           "numpy_fingerprint"]

AVX2_FAMILY: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "MKL_CBWR": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
}
"""Environment variables under which any x86-64 processor with AVX2 takes the kernels of
an AVX2-only one (AMD EPYC Zen 3, Intel Haswell to Alder Lake): torch's vectorised code at
AVX2, MKL's AVX2 branch with its reproducibility mode, OpenBLAS's Haswell kernels. Read
by the libraries when they load: set them before the process starts."""

NUMERIC_VARIABLES = ("ATEN_CPU_CAPABILITY", "MKL_ENABLE_INSTRUCTIONS", "MKL_CBWR",
                     "OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "MKL_DEBUG_CPU_TYPE")
"""The variables that select kernels; :func:`environment` records those that are set."""

_SHAPES = ((34, 256), (256, 256), (256, 9))
"""(in, out) of the paper network's three layers (Sec. 4.2: 34 inputs, 256 x 256, 9
actions), the shapes the probes run at: the BLAS picks its kernels by shape."""


def processor() -> str:
    """The processor's model name and the vector extensions that decide the kernels,
    e.g. ``"AMD EPYC (AuthenticAMD, avx2, avx512f), 2 cores"``."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""

    def field(name: str) -> str:
        m = re.search(rf"^{name}\s*:\s*(.+)$", text, flags=re.MULTILINE)
        return m.group(1).strip() if m else ""

    model = field("model name") or platform.processor() or platform.machine()
    vendor, flags = field("vendor_id"), set(field("flags").split())
    ext = [f for f in ("avx2", "fma", "avx512f") if f in flags]
    parts = ", ".join([p for p in (vendor, *ext) if p])
    return f"{model} ({parts}), {os.cpu_count()} cores" if parts else \
        f"{model}, {os.cpu_count()} cores"


def _openblas_core() -> str:
    """OpenBLAS's core type in numpy (e.g. ``SkylakeX``, ``Haswell``), or ``"unknown"``."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return "unknown"
    libs = sorted({line.split()[-1] for line in maps.splitlines()
                   if "openblas" in line.lower() and line.split()[-1].startswith("/")},
                  key=lambda lib: ("numpy" not in lib, lib))  # numpy's own first (scipy
    # bundles another OpenBLAS, which may name the core otherwise)
    for lib in libs:
        try:
            dll = ctypes.CDLL(lib)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename",
                     "openblas_get_corename64_", "openblas_get_corename"):
            fn = getattr(dll, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return "unknown"


def _mkl_version(config: str) -> str:
    m = re.search(r"Math Kernel Library Version ([^\n]+?)(?: for|\n)", config)
    return m.group(1).strip() if m else "none"


@functools.cache
def torch_fingerprint() -> str:
    """12 hex digits of the bits torch's training kernels give on fixed inputs: the
    forward ``addmm``, the backward ``mm`` and ``sum``, the gradient norms and one fused
    Adam step, at the paper network's shapes and batch 64, on one thread."""
    import torch

    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    outs: list[torch.Tensor] = []
    for n_in, n_out in _SHAPES:
        w = torch.randn(n_out, n_in, generator=gen) * 0.1
        b = torch.randn(n_out, generator=gen)
        inp = torch.randn(64, n_in, generator=gen)
        dz = torch.randn(64, n_out, generator=gen)
        outs += [torch.addmm(b, inp, w.T), torch.mm(dz.t(), inp), torch.mm(dz, w),
                 torch.sum(dz, 0), torch.linalg.vector_norm(w, 2.0).reshape(1)]
    p, g = [torch.randn(256, 256, generator=gen)], [torch.randn(256, 256, generator=gen)]
    m = [torch.randn(256, 256, generator=gen) * 1e-3]
    v = [torch.rand(256, 256, generator=gen) * 1e-4]
    torch._fused_adam_(p, g, m, v, [], [torch.tensor(10.0)], amsgrad=False, lr=1e-4,
                       beta1=0.9, beta2=0.999, weight_decay=0.0, eps=1e-8, maximize=False,
                       grad_scale=None, found_inf=None)
    h = hashlib.sha256()
    for t in [*outs, p[0], m[0], v[0]]:
        h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


@functools.cache
def numpy_fingerprint() -> str:
    """12 hex digits of the bits numpy's kernels give on fixed inputs: float32 matrix
    products at the network's shapes (one observation and a batch of 64, the policy's
    products while training), and the float64 transcendental functions and small linear
    algebra of the macroscopic model and the Kalman filter."""
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for n_in, n_out in _SHAPES:
        w = rng.standard_normal((n_out, n_in)).astype(np.float32)
        x = rng.standard_normal(n_in).astype(np.float32)
        xb = rng.standard_normal((64, n_in)).astype(np.float32)
        h.update((x @ w.T).tobytes())
        h.update((xb @ w.T).tobytes())
    a = rng.standard_normal(1000)
    for y in (np.exp(a), np.log(np.abs(a)), np.power(np.abs(a), 0.7), np.tanh(a)):
        h.update(y.tobytes())
    M = rng.standard_normal((6, 6))
    h.update(np.linalg.inv(M).tobytes())
    h.update((M @ M.T).tobytes())
    return h.hexdigest()[:12]


def fingerprint() -> str:
    """``"<torch>-<numpy>"``: the numerical family of this process (see the module's
    docstring). Equal fingerprints: training computes alike, bit for bit."""
    return f"{torch_fingerprint()}-{numpy_fingerprint()}"


def environment() -> dict[str, Any]:
    """This process's numerical environment: processor, library versions, the kernels
    each library chose, the variables that select them, and the :func:`fingerprint`."""
    import torch

    config = torch.__config__.show()
    return {
        "processor": processor(),
        "torch": torch.__version__,
        "torch CPU capability": torch.backends.cpu.get_cpu_capability(),
        "MKL": _mkl_version(config),
        "numpy": np.__version__,
        "OpenBLAS core": _openblas_core(),
        "variables": {k: os.environ[k] for k in NUMERIC_VARIABLES if k in os.environ},
        "fingerprint": fingerprint(),
    }


def like_committed_runs(env: dict[str, Any] | None = None) -> bool:
    """Whether this process likely trains as the committed runs were trained: an Intel
    processor with AVX-512 (where MKL takes its AVX-512 paths), ATen at AVX-512 and no
    variable selecting other kernels. The committed runs' family was not fingerprinted when
    they were trained, so this is read from the processor, not proven (docs/assumptions.md
    A-30)."""
    env = env or environment()
    return ("GenuineIntel" in env["processor"] and "avx512f" in env["processor"]
            and env["torch CPU capability"] == "AVX512" and not env["variables"])


def describe(env: dict[str, Any] | None = None) -> str:
    """One line: the processor, the kernels each library chose and the fingerprint."""
    env = env or environment()
    var = "; " + ", ".join(f"{k}={v}" for k, v in env["variables"].items()) \
        if env["variables"] else ""
    return (f"{env['processor']}; torch {env['torch CPU capability']}, MKL {env['MKL']}, "
            f"OpenBLAS {env['OpenBLAS core']}{var}; fingerprint {env['fingerprint']}")


def scope_note(env: dict[str, Any] | None = None) -> str:
    """What this process's numerical family means for the committed results (printed once
    by ``reproduce``)."""
    env = env or environment()
    head = f"numerical environment: {describe(env)}."
    if like_committed_runs(env):
        return (head + " Training here should give the committed runs' bits (an Intel "
                "processor with AVX-512, as trained them).")
    return (head + " The evaluation's tables do not depend on it (greedy actions are "
            "portable, docs/assumptions.md A-30); training here gives other bits than the "
            "committed runs (trained on an Intel processor with AVX-512), within the "
            "tolerances of A-30, so runs trained here are not the committed ones.")


def retrain_hint() -> str:
    """Empty where this process likely trains as the committed runs were trained; else a
    sentence for a retraining check that differs: which processor, and why it may."""
    env = environment()
    if like_committed_runs(env):
        return ""
    return (f" This process does not compute as the Intel processor with AVX-512 that trained "
            f"the committed runs ({describe(env)}): their bits are not expected here "
            f"(docs/assumptions.md A-30).")


def main(argv: list[str] | None = None) -> int:
    """``python -m replication.agents.numerics``: print this process's numerical environment;
    ``--avx2 -- CMD ...``: run CMD under :data:`AVX2_FAMILY` (how ``make test-avx2`` and CI
    run the processor-sensitive tests)."""
    import argparse
    import json
    import sys

    ap = argparse.ArgumentParser(prog="python -m replication.agents.numerics",
                                 description=main.__doc__.splitlines()[0])
    ap.add_argument("--avx2", action="store_true",
                    help="run the command that follows '--' under the AVX2 family's variables")
    ap.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = ap.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not args.avx2:
        if cmd:
            ap.error("a command is run only with --avx2")
        print(json.dumps(environment(), indent=1))
        return 0
    if not cmd:
        ap.error("--avx2 needs a command after '--'")
    env = {**os.environ, **AVX2_FAMILY}
    print(f"[numerics] {' '.join(f'{k}={v}' for k, v in AVX2_FAMILY.items())} {' '.join(cmd)}",
          file=sys.stderr, flush=True)
    os.execvpe(cmd[0], cmd, env)
    return 1  # not reached


if __name__ == "__main__":
    raise SystemExit(main())
