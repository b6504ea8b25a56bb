"""``shapebench info``: versions, compute devices and the cache location."""

from __future__ import annotations

import argparse
import json
import sys

from shapebench.run.environment import collect_info


def _run(args: argparse.Namespace) -> int:
    info = collect_info()
    if args.json:
        sys.stdout.write(json.dumps(info, indent=2) + "\n")
        return 0
    lines = [f"shapebench {info['shapebench']} (python {info['python']}, {info['platform']})"]
    for name, version in info["packages"].items():
        lines.append(f"  {name:<18} {version or 'not installed'}")
    devices = info["devices"]
    if devices.get("torch"):
        cuda = devices.get("cuda_devices") if devices.get("cuda") else "not available"
        lines.append(f"  torch device       cpu ({devices.get('threads')} threads); cuda: {cuda}")
    lines.append(f"  cache              {info['cache_dir'] or 'disabled (SHAPEBENCH_CACHE=off)'}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("info", help="versions, torch devices and cache location")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(func=_run)
