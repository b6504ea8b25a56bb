"""Timings rows of fits: wall seconds, and the CUDA-event time of a GPU fit's steps."""

from __future__ import annotations

import pandas as pd

from shapebench.evaluation.timings import fit_timing_rows
from shapebench.reports.figures import timing_table


def test_a_cpu_fit_gives_one_wall_row():
    info = {"seconds": 12.5, "metadata": {"timings": {"train_s": 10.0}, "device": "cpu"}}
    assert fit_timing_rows(info) == [{"stage": "descriptor_fit", "seconds": 12.5,
                                      "device": "cpu-wall"}]
    assert fit_timing_rows({"seconds": 3, "metadata": None})[0]["seconds"] == 3.0


def test_a_gpu_fit_adds_its_cuda_step_time():
    # triplet_cnn's metadata (train_-prefixed keys) and diffusionnet's (device_name)
    tcnn = {"seconds": 100.0, "metadata": {"timings": {
        "train_step_cuda_ms": 42_000.0, "train_device_name": "NVIDIA H100 80GB HBM3"}}}
    dn = {"seconds": 80.0, "metadata": {"timings": {"train_step_cuda_ms": 30_500.0},
                                        "device_name": "NVIDIA H200"}}
    assert fit_timing_rows(tcnn)[1] == {"stage": "descriptor_fit", "seconds": 42.0,
                                        "device": "cuda:NVIDIA H100 80GB HBM3"}
    assert fit_timing_rows(dn)[1] == {"stage": "descriptor_fit", "seconds": 30.5,
                                      "device": "cuda:NVIDIA H200"}
    # the report counts a fit once per (run, dataset, descriptor, device), however many
    # cells carry its rows: two cells of one fit give 100 s wall and 42 s GPU, not twice
    rows = [{**r, "dataset": "d", "descriptor": "tcnn", "matcher": m, "run": ""}
            for m in ("-", "nn") for r in fit_timing_rows(tcnn)]
    table = timing_table(pd.DataFrame(rows)).set_index("device")["seconds"]
    assert table["cpu-wall"] == 100.0
    assert table["cuda:NVIDIA H100 80GB HBM3"] == 42.0
