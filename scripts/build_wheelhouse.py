"""Build the wheelhouse that ``scripts/gpu_run.py --wheelhouse`` installs on a GPU machine.

The GPU machines' image has torch (CUDA), numpy, scipy, pandas, pyarrow, scikit-learn,
scikit-image, matplotlib, safetensors, tqdm, threadpoolctl and filelock, but not the
native geometry libraries, and cannot reach a package index. This script downloads
here, with pip, the wheels of what is missing for the target interpreter and platform
(``--python-version``, default 3.12, manylinux x86-64), at the versions installed in this
environment:

- the native dependencies other than pymeshlab: ``potpourri3d`` (geodesics) and
  ``robust-laplacian``; pymeshlab's wheel alone is larger than the limit below, and the
  GPU path reads meshes with the project's own readers instead; numba (the fast-marching
  kernel) is left out too, its llvmlite wheel alone being 57 MiB: the GPU path's geodesics
  are the heat method's, and ``shapebench.geometry`` imports numba only for fast marching;
- ``platformdirs`` (the cache location), pure Python;
- shapebench itself, built from this checkout (``pip wheel --no-deps``).

The total must stay under ``--limit-mib`` (default 60 MiB) so that the folder travels
with the working tree; the script fails, listing the sizes, when it does not.

Usage (from the repository root; the folder should be git-ignored)::

    python scripts/build_wheelhouse.py --dest .whl
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from importlib import metadata
from pathlib import Path

NATIVE = ("potpourri3d", "robust-laplacian")
PURE = ("platformdirs",)
EXCLUDED = ("pymeshlab",)  # larger than the limit alone; the GPU path does not use it
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_24_x86_64",
             "manylinux_2_17_x86_64", "manylinux2014_x86_64", "manylinux1_x86_64")
MIB = 1024 * 1024


def pinned(names: tuple[str, ...]) -> list[str]:
    """``name==version`` of each package as installed here (unpinned if it is not)."""
    out = []
    for name in names:
        try:
            out.append(f"{name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(name)
    return out


def download_command(requirements: list[str], dest: Path, python_version: str,
                     binary_only: bool = True) -> list[str]:
    """The ``pip download`` command for ``requirements`` into ``dest``."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "-d", str(dest),
           "--python-version", python_version, "--implementation", "cp"]
    if binary_only:
        cmd += ["--only-binary=:all:"]
        for platform in PLATFORMS:
            cmd += ["--platform", platform]
    return cmd + requirements


def check_size(dest: Path, limit_mib: float) -> tuple[float, list[tuple[str, float]]]:
    """Total MiB of the wheels in ``dest`` and each wheel's size; raises ``SystemExit``
    past ``limit_mib`` or when an excluded package slipped in."""
    sizes = sorted(((p.name, p.stat().st_size / MIB) for p in dest.glob("*.whl")),
                   key=lambda item: -item[1])
    for name, _ in sizes:
        if any(name.lower().startswith(x.replace("-", "_")) for x in EXCLUDED):
            raise SystemExit(f"{dest}: {name} must not be in the wheelhouse")
    total = sum(size for _, size in sizes)
    if total > limit_mib:
        listing = ", ".join(f"{name} {size:.1f} MiB" for name, size in sizes)
        raise SystemExit(f"{dest}: {total:.1f} MiB of wheels, over the {limit_mib:g} MiB "
                         f"limit ({listing})")
    return total, sizes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dest", type=Path, default=Path(".whl"))
    parser.add_argument("--python-version", default="3.12",
                        help="the GPU machine's interpreter (default 3.12)")
    parser.add_argument("--limit-mib", type=float, default=60.0)
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    args = parser.parse_args(argv)
    repo = Path(__file__).resolve().parents[1]
    commands = [download_command(pinned(NATIVE), args.dest, args.python_version),
                download_command(pinned(PURE), args.dest, args.python_version),
                [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                 "-w", str(args.dest), str(repo)]]
    if args.dry_run:
        for cmd in commands:
            sys.stdout.write(" ".join(cmd) + "\n")
        return 0
    args.dest.mkdir(parents=True, exist_ok=True)
    for cmd in commands:
        subprocess.run(cmd, check=True)
    total, sizes = check_size(args.dest, args.limit_mib)
    for name, size in sizes:
        sys.stdout.write(f"{size:7.2f} MiB  {name}\n")
    sys.stdout.write(f"{total:7.2f} MiB in {args.dest} (limit {args.limit_mib:g} MiB)\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
