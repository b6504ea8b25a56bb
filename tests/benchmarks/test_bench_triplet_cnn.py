"""Speed of the triplet_cnn descriptor: features, CNN, cold descriptor, training steps.

Run explicitly (benchmarks are not collected by default)::

    OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_triplet_cnn.py \
        --benchmark-only -s

Goals checked here (on one thread, in CPU seconds of this process, because the machine
is shared and wall time varies by 2x or more; wall time is printed too):

* all descriptors of a 5,000-vertex FAUST_r mesh, cold (no cached spectrum: eigenpairs,
  HKS/WKS, multi-scale features, CNN) under 6 s, for both recipes, with the kernels the
  probe picks on this machine (float32 counts unless int8 is faster here); and, for
  ``improved``, under 6 s of wall time on two threads (``-k two_threads``, idle machine);
* one 512-row block of the region statistics with the int8 and the float32 counts
  (the int8 path was the only one before the probe): both timed, the ratio printed;
* the features of all 5,000 vertices (warm spectrum) under 5 s;
* training throughput (triplets/s, batch 64, fp32 and bf16 autocast, channels-last) is
  measured and printed.

Mesh: FAUST_r ``tr_reg_080`` (skipped without the real data). The network weights are
a fresh initialisation (the time does not depend on them) and the feature normalisation
is fitted on that one mesh.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

torch = pytest.importorskip("torch")

from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor  # noqa: E402
from shapebench.descriptors.triplet_cnn import features as F  # noqa: E402
from shapebench.descriptors.triplet_cnn.network import (  # noqa: E402
    DescriptorCNN,
    TripletNetwork,
    triplet_loss,
)
from shapebench.geometry.cache import Cache  # noqa: E402

COLD_SECONDS_GOAL = 6.0  # issue 12, on CPUs with and without AMX/VNNI
FEATURES_SECONDS_GOAL = 5.0


@pytest.fixture(scope="module")
def mesh(data_root):
    from shapebench.geometry.io import read_mesh

    path = data_root / "SGA18/FAUST/vtx_5k/tr_reg_080.off"
    if not path.exists():
        pytest.skip(f"{path} not found")
    return read_mesh(path)


def _descriptor(recipe: str, mesh) -> TripletCNNDescriptor:
    desc = TripletCNNDescriptor(recipe=recipe, device="cpu", num_threads=1)
    r = F.get_recipe(recipe)
    desc.model_ = DescriptorCNN(in_channels=r.n_channels, signature_skip=bool(
        desc._training_setting("signature_skip"))).eval()
    desc.norm_ = F.fit_normalisation([F.shape_spectrum(mesh, r)], r, n_points=50,
                                     shapes=[mesh])
    desc.recipe_ = r.to_dict()
    desc.history_, desc.train_info_ = [], {}
    return desc


def _cpu_and_wall(fn):
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - cpu, time.perf_counter() - wall


@pytest.mark.parametrize("recipe", ["paper", "improved", "oriented"])
def test_cold_descriptor_of_a_5k_mesh(benchmark, mesh, recipe):
    torch.set_num_threads(1)
    desc = _descriptor(recipe, mesh)
    with threadpool_limits(1):
        def run():
            return desc.time_compute(mesh, cache=Cache(None))

        timings, cpu, wall = _cpu_and_wall(lambda: benchmark.pedantic(run, rounds=1,
                                                                      iterations=1))
    print(f"\n{recipe}: cold descriptor of {mesh.n_vertices} vertices: {cpu:.2f} s CPU, "
          f"{wall:.2f} s wall; stages {timings}")
    assert cpu < COLD_SECONDS_GOAL


def test_cold_descriptor_on_two_threads(benchmark, mesh):
    """The same cold descriptor (``improved``) on both cores of a 2-core machine: two torch
    and two BLAS threads, the goal read as wall time (the one-thread test above reads it
    as CPU time). Meaningful only on an otherwise idle machine."""
    torch.set_num_threads(2)
    try:
        desc = _descriptor("improved", mesh)
        desc.num_threads = 2
        with threadpool_limits(2):
            timings, cpu, wall = _cpu_and_wall(lambda: benchmark.pedantic(
                lambda: desc.time_compute(mesh, cache=Cache(None)), rounds=1, iterations=1))
    finally:
        torch.set_num_threads(1)
    print(f"\nimproved, 2 threads: cold descriptor of {mesh.n_vertices} vertices: {wall:.2f} s "
          f"wall, {cpu:.2f} s CPU; stages {timings}")
    assert wall < COLD_SECONDS_GOAL


def test_features_of_all_vertices(benchmark, mesh):
    recipe = F.get_recipe("paper")
    spectrum = F.shape_spectrum(mesh, recipe)
    norm = F.fit_normalisation([spectrum], recipe, n_points=50)
    with threadpool_limits(1):
        out, cpu, wall = _cpu_and_wall(lambda: benchmark.pedantic(
            F.features_from_spectrum, args=(spectrum, recipe, norm), rounds=1, iterations=1))
    print(f"\nfeatures of {out.shape[0]} vertices: {cpu:.2f} s CPU, {wall:.2f} s wall")
    assert out.shape == (mesh.n_vertices, 64, 64)
    assert cpu < FEATURES_SECONDS_GOAL


@pytest.mark.parametrize("channels", [1, 2])
@pytest.mark.parametrize("amp", ["off", "bf16"])
def test_training_throughput(benchmark, amp, channels):
    """One SGD step on 64 triplets (192 images), channels-last; prints triplets/s.

    ``channels=1``: the paper's input; ``2``: the ``improved`` recipe's.
    """
    torch.set_num_threads(1)
    x = torch.rand(192, channels, 64, 64, generator=torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    net = TripletNetwork(in_channels=channels).to(memory_format=torch.channels_last)
    opt = torch.optim.SGD(net.parameters(), lr=0.01, momentum=0.9, weight_decay=5e-4)
    xc = x.contiguous(memory_format=torch.channels_last)
    losses = []

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp == "bf16"):
            z = net.cnn(xc)
        loss = triplet_loss(*torch.chunk(z.float(), 3))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))

    step()  # warm-up
    cpu = time.process_time()
    benchmark.pedantic(step, rounds=10, iterations=1)
    cpu = (time.process_time() - cpu) / 10
    print(f"\ntraining step, {channels} channel(s), amp={amp}: {64 / cpu:.0f} triplets/s "
          "(CPU time, 1 thread), "
          f"{64 / benchmark.stats.stats.mean:.0f} triplets/s (wall)")
    assert np.isfinite(losses).all()


def test_count_kernels_int8_vs_float32(benchmark):
    """Both paths of the histogram counts on one full-size block; prints the ratio.

    One block of ``features.region_statistics`` on a 5,000-vertex mesh: a (512, 5000) ball
    mask times the (5000, 1024) soft one-hot matrix. float32 is the default; int8
    (``torch._int_mm``) is used only where ``kernels.int8_counts_probe`` finds it faster.
    A regression of either path on either kind of CPU shows in the printed ratio.
    """
    from shapebench.descriptors.kernels import count_workload, int8_counts_probe

    torch.set_num_threads(1)
    mask, onehot = count_workload(b=512, n=5000, c=1024)
    mask_f, onehot_f = mask.float(), onehot.float()
    with threadpool_limits(1):
        f32, f32_cpu, f32_wall = _cpu_and_wall(lambda: benchmark.pedantic(
            lambda: mask_f @ onehot_f, rounds=3, iterations=1))
        i8, i8_cpu, i8_wall = _cpu_and_wall(lambda: torch._int_mm(mask, onehot))
    probe = int8_counts_probe(use_cache=False)
    print(f"\ncounts 512x5000x1024: float32 {f32_cpu / 3:.3f} s CPU, int8 _int_mm {i8_cpu:.3f} s "
          f"CPU: int8 / float32 = {i8_cpu / (f32_cpu / 3):.1f}x; probe verdict: "
          f"{'int8' if probe['use'] else 'float32'} (speedup {probe.get('speedup', 0):.3f})")
    assert torch.equal(f32, i8.float())


@pytest.mark.parametrize("channels", [1, 2])
def test_amp_probe_bf16_vs_float32(benchmark, channels):
    """The probe behind ``amp="auto"``: one training step both ways; prints the ratio."""
    from shapebench.descriptors.triplet_cnn.training import amp_probe

    torch.set_num_threads(1)
    with threadpool_limits(1):
        v = benchmark.pedantic(amp_probe, args=(channels, 64, torch.device("cpu")), rounds=1,
                               iterations=1)
    print(f"\ntraining step, {channels} channel(s): float32 {v['float32_s']:.3f} s, bf16 "
          f"{v['fast_s']:.3f} s: float32 / bf16 = {v['speedup']:.2f}x, rel. error "
          f"{v['rel_error']:.1e} -> amp='auto' uses {'bf16' if v['use'] else 'float32'}")
    assert v["rel_error"] < 0.1


def test_region_block_int8_vs_float32(benchmark, mesh, monkeypatch):
    """One 512-row block of ``region_statistics`` (all four balls) with each count kernel.

    Before the kernel probe the int8 path was always taken; this prints what it costs on
    this CPU against the float32 path, and the difference over the 10 blocks of a 5K mesh.
    """
    torch.set_num_threads(1)
    recipe = F.get_recipe("improved")
    spectrum = F.shape_spectrum(mesh, recipe)
    norm = F.fit_normalisation([spectrum], recipe, n_points=50)
    sig = F.standardized_signature(spectrum, recipe, norm)
    rows = np.arange(512)
    out, cpu = {}, {}
    with threadpool_limits(1):
        for use in (False, True):
            monkeypatch.setattr(F, "use_int8_counts", lambda use=use: use)
            out[use], cpu[use], _ = _cpu_and_wall(lambda: F.region_statistics(
                sig, spectrum, recipe, norm.bin_edges, rows=rows))
    benchmark.extra_info.update({"float32_cpu_s": cpu[False], "int8_cpu_s": cpu[True]})
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    blocks = -(-mesh.n_vertices // 512)
    print(f"\nregion statistics, 512 rows: float32 {cpu[False]:.2f} s CPU, int8 {cpu[True]:.2f} s "
          f"CPU: int8 / float32 = {cpu[True] / cpu[False]:.1f}x; over {blocks} blocks the int8 "
          f"path costs {blocks * (cpu[True] - cpu[False]):+.1f} s")
    np.testing.assert_array_equal(out[False]["his"], out[True]["his"])
