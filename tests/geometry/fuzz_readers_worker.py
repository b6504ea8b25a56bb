"""Worker of ``test_fuzz_readers.py``: read thousands of mutated mesh files, report as JSON.

Run as ``python fuzz_readers_worker.py SEED N_PER_FORMAT WORKDIR``. Seed files (ASCII OFF,
ASCII and binary PLY, OBJ with relative indices and polygons) are mutated by a seeded
mutator: numbers replaced by hostile values (huge, negative, zero, NaN), header counts
inflated, lines deleted, duplicated or swapped, bytes flipped, inserted or truncated. Each
file is read with ``read_mesh(validate=False)``; a :class:`MeshFormatError` is the only
acceptable failure. The last line of stdout is a JSON summary with the other failures and
this process's peak resident memory.
"""

from __future__ import annotations

import json
import re
import resource
import sys
from pathlib import Path

import numpy as np

from shapebench.geometry.io import MeshFormatError, read_mesh, write_mesh
from shapebench.geometry.primitives import icosphere

HOSTILE = [b"0", b"-1", b"-5", b"3", b"10000", b"-1000000", b"2147483648", b"4294967296",
           b"9223372036854775808", b"100000000", b"1000000000", b"1e999", b"nan", b"-inf",
           b"-0", b"1.5", b"x", b"", b"99999999999999999999999999"]



def peak_rss_kib() -> int:
    """Peak resident memory of this process image, in KiB.

    ``/proc/self/status`` ``VmHWM`` is the high-water mark of this address space, which
    starts afresh at ``exec``. ``getrusage``'s ``ru_maxrss`` does not: Linux carries the
    pre-``exec`` peak over, so a child forked from a large pytest process would report the
    parent's size. ``ru_maxrss`` is the fallback where ``/proc`` is missing.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

def seed_files(workdir: Path) -> dict[str, bytes]:
    shape = icosphere(0)
    files = {}
    for suffix in (".off", ".ply", ".obj"):
        path = workdir / f"seed{suffix}"
        write_mesh(path, shape)
        files[suffix] = path.read_bytes()
    v, f = shape.vertices, shape.faces
    obj = "".join(f"v {x} {y} {z}\n" for x, y, z in v) + "vt 0 0\nvn 0 0 1\n"
    obj += "".join(f"f {a - 12}/1 {b - 12}//1 {c - 12}/1/1\n" for a, b, c in f[:10])
    obj += "".join(f"f {a + 1} {b + 1} {c + 1} {c + 1}\n" for a, b, c in f[10:])
    files["rel.obj"] = obj.encode()
    header = ("ply\nformat binary_little_endian 1.0\ncomment fuzz\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(f)}\n"
              "property list uchar int vertex_indices\nend_header\n").encode()
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, f
    files["bin.ply"] = header + v.astype("<f4").tobytes() + faces.tobytes()
    return files


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    for _ in range(int(rng.integers(1, 4))):
        kind = int(rng.integers(0, 8))
        if kind <= 2:  # replace a number (header counts included) by a hostile one
            numbers = list(re.finditer(rb"-?\d+(\.\d+)?", data))
            if numbers:
                m = numbers[int(rng.integers(len(numbers)))]
                value = HOSTILE[int(rng.integers(len(HOSTILE)))]
                data = data[:m.start()] + value + data[m.end():]
        elif kind == 3:  # delete, duplicate or swap lines
            lines = data.split(b"\n")
            i, j = (int(x) for x in rng.integers(0, len(lines), 2))
            op = int(rng.integers(3))
            if op == 0:
                del lines[i]
            elif op == 1:
                lines.insert(i, lines[j])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        elif kind == 4:  # truncate
            data = data[:int(rng.integers(0, len(data) + 1))]
        elif kind == 5:  # flip bytes
            buf = bytearray(data)
            for _ in range(int(rng.integers(1, 6))):
                if buf:
                    buf[int(rng.integers(len(buf)))] = int(rng.integers(256))
            data = bytes(buf)
        elif kind == 6:  # insert random bytes
            at = int(rng.integers(0, len(data) + 1))
            data = data[:at] + rng.integers(0, 256, int(rng.integers(1, 9))).astype(
                np.uint8).tobytes() + data[at:]
        else:  # overwrite four bytes with a huge little-endian integer (binary bodies)
            at = int(rng.integers(0, max(len(data) - 4, 1)))
            data = data[:at] + (0x7FFFFFF0).to_bytes(4, "little") + data[at + 4:]
    return data


def main() -> None:
    seed, per_format, workdir = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    rng = np.random.default_rng(seed)
    seeds = seed_files(workdir)
    counts = {"read": 0, "refused": 0}
    failures = []
    for name, base in seeds.items():
        suffix = "." + name.rsplit(".", 1)[-1]
        for i in range(per_format):
            path = workdir / f"m{i}{suffix}"
            path.write_bytes(mutate(base, rng))
            try:
                read_mesh(path, validate=False)
                counts["read"] += 1
            except MeshFormatError:
                counts["refused"] += 1
            except Exception as exc:  # noqa: BLE001 - any other failure is what we look for
                kept = workdir / f"fail{len(failures)}{suffix}"
                kept.write_bytes(path.read_bytes())
                failures.append(f"{name}#{i} ({kept}): {type(exc).__name__}: {exc}"[:300])
    peak_kib = peak_rss_kib()
    print(json.dumps({**counts, "failures": failures, "peak_rss_mib": peak_kib / 1024}))


if __name__ == "__main__":
    main()
