"""Speed of the diffusionnet descriptor: cold descriptor, operators vs geomfum, training steps.

Run explicitly (benchmarks are not collected by default)::

    OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_diffusionnet.py \
        --benchmark-only -s

Goal checked here (one thread, CPU seconds of this process, because the machine is shared
and wall time varies by 2-5x; wall time is printed too): the descriptor of a 5,000-vertex
FAUST_r mesh from a cold cache (eigenpairs, frames, gradient, WKS, network) in <= 4 s.
The network has fresh weights (the time does not depend on them), the registered default
size (width 128, 4 blocks) and the ``learned_faust_r`` config's (width 64).

The operator comparison with geomfum's DiffusionNet wrapper (the maintained implementation
considered for reuse, docs/diffusionnet.md) runs only where ``geomfum`` is importable.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

torch = pytest.importorskip("torch")

from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor  # noqa: E402
from shapebench.descriptors.diffusionnet.network import DiffusionNet  # noqa: E402
from shapebench.descriptors.diffusionnet.operators import shape_operators  # noqa: E402
from shapebench.descriptors.diffusionnet.training import (  # noqa: E402
    contrastive_loss,
    forward,
)
from shapebench.geometry.cache import Cache  # noqa: E402

COLD_SECONDS_GOAL = 4.0


@pytest.fixture(scope="module")
def mesh(data_root):
    from shapebench.geometry.io import read_mesh

    path = data_root / "SGA18/FAUST/vtx_5k/tr_reg_080.off"
    if not path.exists():
        pytest.skip(f"{path} not found")
    return read_mesh(path)


def _descriptor(width: int) -> DiffusionNetDescriptor:
    desc = DiffusionNetDescriptor(width=width, device="cpu", num_threads=1)
    desc.input_shift_, desc.input_scale_ = np.zeros(desc.n_wks), np.ones(desc.n_wks)
    torch.manual_seed(0)
    desc.model_ = DiffusionNet(desc.n_wks, desc.out_dim, width, desc.n_blocks,
                               l2_normalize=True).eval()
    desc.history_, desc.train_info_ = [], {}
    return desc


def _cpu_and_wall(fn):
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - cpu, time.perf_counter() - wall


@pytest.mark.parametrize("width", [128, 64])
def test_cold_descriptor_of_a_5k_mesh(benchmark, mesh, width):
    torch.set_num_threads(1)
    desc = _descriptor(width)
    with threadpool_limits(1):
        timings, cpu, wall = _cpu_and_wall(lambda: benchmark.pedantic(
            lambda: desc.time_compute(mesh, cache=Cache(None)), rounds=1, iterations=1))
    print(f"\ndiffusionnet width {width}: cold descriptor of {mesh.n_vertices} vertices: "
          f"{cpu:.2f} s CPU, {wall:.2f} s wall; stages {timings}")
    assert cpu < COLD_SECONDS_GOAL


def test_operators_vs_geomfum(benchmark, mesh):
    """Our operators (project eigensolver + FEM gradient) against geomfum's, same mesh, k=128."""
    geomfum = pytest.importorskip("geomfum.wrap.diffusionnet")
    from geomfum.shape import TriangleMesh

    with threadpool_limits(1):
        _, ours_cpu, ours_wall = _cpu_and_wall(lambda: benchmark.pedantic(
            shape_operators, args=(mesh,), kwargs={"k": 128, "cache": Cache(None)}, rounds=1,
            iterations=1))
        extractor = geomfum.DiffusionnetFeatureExtractor(in_channels=3, k=128)
        extractor.device = "cpu"
        _, theirs_cpu, theirs_wall = _cpu_and_wall(lambda: extractor._get_operators(
            TriangleMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), k=128))
    print(f"\noperators k=128: shapebench {ours_cpu:.2f} s CPU ({ours_wall:.2f} wall), geomfum "
          f"{theirs_cpu:.2f} s CPU ({theirs_wall:.2f} wall): geomfum / shapebench = "
          f"{theirs_cpu / ours_cpu:.2f}x")


@pytest.mark.parametrize("width", [128, 64])
@pytest.mark.parametrize("amp", ["off", "bf16"])
def test_training_step(benchmark, mesh, width, amp):
    """One contrastive step on a pair of 5K-vertex shapes (2,048 pairs); prints steps/s."""
    torch.set_num_threads(1)
    desc = _descriptor(width)
    item = desc._prepared_from(desc._operators(mesh), None, "cpu")
    model = desc.model_.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    losses = []

    def step():
        za, zb = forward(model, item, None, amp), forward(model, item, None, amp)
        idx = torch.randperm(mesh.n_vertices, generator=gen)[:2048]
        loss = contrastive_loss(za[idx], zb[idx], 0.07)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))

    step()  # warm-up
    with threadpool_limits(1):
        _, cpu, _ = _cpu_and_wall(lambda: benchmark.pedantic(step, rounds=3, iterations=1))
    print(f"\ndiffusionnet width {width}, amp={amp}: training step {cpu / 3:.2f} s CPU "
          f"({benchmark.stats.stats.mean:.2f} s wall)")
    assert np.isfinite(losses).all()
