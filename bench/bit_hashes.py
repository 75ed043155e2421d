"""SHA-256 of every leaf of short runs' training state and metrics: a refactor's bit check.

    PJRT_NPROC=1 python bench/bit_hashes.py > before.json   # on the old code
    PJRT_NPROC=1 python bench/bit_hashes.py --check before.json
    PJRT_NPROC=1 python bench/bit_hashes.py --check results/bench/bit_hashes.json

Each case is one ``python -m train.dqn`` run on one process (``--devices 1``). ``paper``
runs 10 episodes of the paper preset: 20 000 steps, past Adam step 18 013 where the lazy
optimiser enters its steady phase. The quick cases cover every optimiser, observation
mode and learner option path. The hashes hold for one backend, JAX version and CPU: XLA's
CPU code depends on the vector instructions the CPU has, and rounds differently with
other ones. The file records them (``platform``); ``--check`` names a mismatch.

Every case has a ``digest`` (:func:`digest`: 12 hex digits over its leaf hashes). The
committed ``results/bench/bit_hashes.json`` is the record of what the presets' runs give:
``--check`` on it fails when a case's results moved, and :func:`undocumented` fails when a
digest of the file is not named in CHANGELOG.md. So a change that moves results must
rewrite the file and say in the changelog which results it moved (tests/test_bit_hashes.py
checks the second rule in the default suite; the first needs the runs, ``-m slow``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

CHANGELOG = Path(__file__).resolve().parents[1] / "CHANGELOG.md"
COMMON = ["--seeds", "1", "--devices", "1", "--no-reference", "--no-plot", "--no-progress"]
QUICK = ["--preset", "quick", "--episodes", "6", "--chunk-episodes", "3"]
CASES = {
    "paper": ["--preset", "paper", "--episodes", "10", "--chunk-episodes", "5"],
    "quick": QUICK,
    "quick_sparse_adam": [*QUICK, "--optimizer", "sparse_adam"],
    "quick_adam_dense": [*QUICK, "--optimizer", "adam_dense"],
    "quick_train_every": [*QUICK, "--train-every", "4"],
    "quick_options": [*QUICK, "--double-dqn", "--n-step", "3", "--loss", "huber"]
    + ["--target-update-unit", "steps", "--target-update-every", "50", "--target-tau", "0.5"],
    "tuned_features": ["--preset", "tuned", "--episodes", "4", "--chunk-episodes", "2"]
    + ["--episode-length", "100"],
}


#: CPU flags that change the code XLA generates for this project's programs.
CPU_FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_bf16", "amx_tile")


def platform() -> dict:
    """The backend, JAX version, CPU model and the :data:`CPU_FLAGS` it has."""
    import jax

    model, flags = "unknown", set()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model == "unknown":
                model = value.strip()
            if key.strip() == "flags" and not flags:
                flags = set(value.split())
    return {
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "cpu": model,
        "cpu_flags": [f for f in CPU_FLAGS if f in flags],
    }


def leaf_hashes(path: Path) -> dict[str, str]:
    with np.load(path) as arrays:
        return {k: hashlib.sha256(arrays[k].tobytes()).hexdigest()[:16] for k in arrays.files}


def digest(hashes: dict[str, str]) -> str:
    """One case's 12-hex-digit digest over its sorted leaf hashes (``digest`` left out)."""
    joined = "".join(f"{k}={v};" for k, v in sorted(hashes.items()) if k != "digest")
    return hashlib.sha256(joined.encode()).hexdigest()[:12]


def undocumented(expected: dict, changelog: str) -> list[str]:
    """The cases of a hash file whose digest CHANGELOG.md's text does not name."""
    return [
        name
        for name, hashes in expected.items()
        if name != "platform" and digest(hashes) not in changelog
    ]


def run_case(name: str, out: Path) -> dict[str, str]:
    from train import dqn

    with contextlib.redirect_stdout(sys.stderr):  # stdout carries the hashes alone
        dqn.main([*CASES[name], *COMMON, "--out", str(out), "--name", name])
    hashes = {f"metrics{k}": v for k, v in leaf_hashes(out / name / "metrics.npz").items()}
    hashes.update(leaf_hashes(out / name / "checkpoint.npz"))
    return {**hashes, "digest": digest(hashes)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument("--check", type=Path, help="compare with the hashes in this JSON file")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as out:
        hashes = {name: run_case(name, Path(out)) for name in args.cases}
    if args.check is None:
        print(json.dumps({"platform": platform(), **hashes}, indent=1, sort_keys=True))
        return 0
    expected = json.loads(args.check.read_text())
    made_on = expected.get("platform")
    if made_on != platform():
        print(f"note: {args.check} was made on {made_on}; this is {platform()}")
    differ = {
        name: sorted(k for k in hashes[name] if hashes[name][k] != expected.get(name, {}).get(k))
        for name in args.cases
    }
    for name, keys in differ.items():
        print(f"{name}: {'identical' if not keys else f'{len(keys)} leaves differ: {keys[:4]}'}")
    if any(differ.values()):
        print(
            "results moved: if that is meant, write the new hashes over the file "
            "(bench/bit_hashes.py > FILE) and name each moved case's new digest in CHANGELOG.md"
        )
    missing = undocumented(expected, CHANGELOG.read_text()) if CHANGELOG.exists() else []
    for name in missing:
        print(f"{name}: digest {digest(expected[name])} of {args.check} is not in CHANGELOG.md")
    return 1 if any(differ.values()) or missing else 0


if __name__ == "__main__":
    sys.exit(main())
