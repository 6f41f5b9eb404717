"""The numerical environment: fingerprint, description, the AVX2 family's variables."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from replication.agents import numerics

pytestmark = pytest.mark.numerics

_CHILD = ("import json; from replication.agents import numerics as n; "
          "print(json.dumps(n.environment()))")


def _child(extra: dict[str, str] | None = None) -> dict:
    """The environment of a fresh process: this one's variables, or (with ``extra``) none of
    the kernel-selecting ones but ``extra``."""
    env = dict(os.environ) if extra is None else {
        **{k: v for k, v in os.environ.items() if k not in numerics.NUMERIC_VARIABLES}, **extra}
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out)


def test_environment_names_the_kernels_and_the_fingerprint():
    env = numerics.environment()
    assert {"processor", "torch", "torch CPU capability", "MKL", "numpy", "OpenBLAS core",
            "variables", "fingerprint"} <= set(env)
    assert env["fingerprint"] == numerics.fingerprint()
    torch_fp, numpy_fp = env["fingerprint"].split("-")
    assert len(torch_fp) == len(numpy_fp) == 12
    assert env["OpenBLAS core"] != "unknown"  # numpy's wheel bundles OpenBLAS
    assert env["fingerprint"] in numerics.describe(env)


def test_fingerprint_is_the_same_in_a_fresh_process():
    """The probes are deterministic: a second process with the same variables agrees."""
    assert _child()["fingerprint"] == numerics.fingerprint()


@pytest.mark.slow
def test_the_avx2_family_takes_effect_in_a_new_process():
    """The variables select torch's AVX2 code and OpenBLAS's Haswell kernels, and the
    environment records them."""
    env = _child(numerics.AVX2_FAMILY)
    assert env["torch CPU capability"] == "AVX2"
    assert env["OpenBLAS core"] == "Haswell"
    assert env["variables"] == numerics.AVX2_FAMILY


def test_main_runs_a_command_under_the_avx2_family():
    out = subprocess.run([sys.executable, "-m", "replication.agents.numerics", "--avx2", "--",
                          sys.executable, "-c",
                          "import os; print(os.environ['OPENBLAS_CORETYPE'])"],
                         check=True, capture_output=True, text=True)
    assert out.stdout.strip() == numerics.AVX2_FAMILY["OPENBLAS_CORETYPE"]
    bad = subprocess.run([sys.executable, "-m", "replication.agents.numerics", "--avx2"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "needs a command" in bad.stderr


@pytest.mark.parametrize(("processor", "capability", "variables", "like"), [
    ("Intel Xeon (GenuineIntel, avx2, fma, avx512f), 2 cores", "AVX512", {}, True),
    ("Intel Xeon (GenuineIntel, avx2, fma, avx512f), 2 cores", "AVX2",
     {"ATEN_CPU_CAPABILITY": "avx2"}, False),
    ("AMD EPYC (AuthenticAMD, avx2, fma, avx512f), 2 cores", "AVX512", {}, False),
    ("AMD EPYC (AuthenticAMD, avx2, fma), 2 cores", "AVX2", {}, False),
])
def test_scope_note_says_whether_training_matches_the_committed_runs(processor, capability,
                                                                     variables, like):
    env = {"processor": processor, "torch CPU capability": capability, "MKL": "2024.2",
           "OpenBLAS core": "SkylakeX", "variables": variables, "fingerprint": "a-b"}
    assert numerics.like_committed_runs(env) is like
    note = numerics.scope_note(env)
    assert processor in note and "fingerprint a-b" in note
    assert ("other bits than the committed runs" in note) is not like
