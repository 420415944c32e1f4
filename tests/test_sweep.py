"""Design sweeps: config checks, machine variants, outputs, and the same results locally and
on a Dask cluster (a LocalCluster here), for the sweep and the optimiser."""

import csv

import numpy as np
import pytest

from spheresim.errors import InputError
from spheresim.model.machine import load_machine
from spheresim.pipeline.sweep import (
    DaskExecutor,
    LocalExecutor,
    design_table,
    load_sweep_config,
    machine_variant,
    optimize,
    run_sweep,
    write_outputs,
)

CONFIG = """
[base]
machine = "as-built"
controller = "pole-placement"
chunk_size = 2

[grid]
"machine.outer.gear_ratio" = [40, 58]
"machine.motor" = ["big", "small"]

[random]
n = 2
seed = 3
"controller.settling_time_s" = [0.8, 1.5]

[motors.big]
peak_torque = 250.0
[motors.small]
rotor_inertia = 0.06
peak_torque = 100.0
current_limit = 19.6

[scenarios]
step = { step_times_s = [0.1, 0.1, 0.1], amplitude_rad = [1.0, 0.5, 0.5], duration_s = 2.5 }

[goals]
min_torque_margin = 0.05
max_settling_time_s = 2.0

[optimize]
objective = "max_settling_time_s"
maxiter = 2
popsize = 5
seed = 1
[optimize.bounds]
"controller.settling_time_s" = [0.6, 1.6]
"""


@pytest.fixture(scope="module")
def config():
    return load_sweep_config(text=CONFIG)


@pytest.fixture(scope="module")
def local(config):
    return run_sweep(config, executor=LocalExecutor())


@pytest.fixture(scope="module")
def dask_executor():
    distributed = pytest.importorskip("dask.distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    client = distributed.Client(cluster)
    yield DaskExecutor(client)
    client.close()
    cluster.close()


def test_design_table_is_grid_times_sample(config):
    rows = design_table(config)
    assert len(rows) == 2 * 2 * 2
    assert [r["design"] for r in rows] == list(range(8))
    assert {r["machine.motor"] for r in rows} == {"big", "small"}
    st = sorted({r["controller.settling_time_s"] for r in rows})
    assert len(st) == 2 and all(0.8 <= v <= 1.5 for v in st)
    assert design_table(config) == rows  # the seed fixes the sample


def test_machine_variant_applies_gears_and_motor_tables(config):
    base = load_machine("as-built")
    m = machine_variant(base, {"outer.gear_ratio": 40, "motor": "small"}, config.motors)
    assert m.outer.gear_ratio == 40 and m.middle.gear_ratio == base.middle.gear_ratio
    for s in m.spheres:
        assert s.motor.peak_torque == 100.0 and s.motor.rotor_inertia == 0.06
        assert s.motor.resistance == base.outer.motor.resistance
    with pytest.raises(InputError, match="no \\[motors.huge\\] table"):
        machine_variant(base, {"motor": "huge"}, config.motors)
    with pytest.raises(Exception, match="gear_ratio"):
        machine_variant(base, {"inner.gear_ratio": -3}, config.motors)


def test_sweep_rows_and_goals(local):
    assert len(local.designs) == 8 and len(local.runs) == 8
    for d in local.designs:
        assert np.isfinite(d["min_torque_margin"])
        if d["min_torque_margin"] < 0.05:
            assert not d["meets_goals"] and "min_torque_margin" in d["failed_goals"]
    # The bigger ratio and the bigger motor leave more torque margin.
    by = {(d["machine.outer.gear_ratio"], d["machine.motor"], d["controller.settling_time_s"]):
          d["min_torque_margin"] for d in local.designs}
    for (g, mot, st), v in by.items():
        if mot == "small":
            assert by[(g, "big", st)] > v


def test_outputs(local, tmp_path):
    files = write_outputs(local, tmp_path)
    for name in files.values():
        assert (tmp_path / name).stat().st_size > 0
    with open(tmp_path / "designs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and "meets_goals" in rows[0]
    if "designs_parquet" in files:
        import pyarrow.parquet as pq

        assert pq.read_table(tmp_path / "designs.parquet").num_rows == 8


@pytest.mark.slow  # a 2-process Dask cluster (~15 s in CI); the optimiser's twin is slow too
def test_dask_gives_the_same_results(config, local, dask_executor):
    remote = run_sweep(config, executor=dask_executor)
    assert remote.executor == "dask"
    assert remote.runs == local.runs
    assert remote.designs == local.designs


@pytest.fixture(scope="module")
def optimum(config):
    return optimize(config, executor=LocalExecutor())


@pytest.mark.slow  # the optimiser's generations and its serial kernel's compilation (~30 s)
def test_optimiser_finds_a_settling_time_within_its_bounds(optimum):
    a = optimum
    assert 0.6 <= a.x["controller.settling_time_s"] <= 1.6
    assert a.cost == pytest.approx(a.design["max_settling_time_s"] + 1000.0
                                   * a.design["unmet_goals"])


@pytest.mark.slow  # the optimiser again on dask (20 s); the sweep's dask equality is default
def test_optimiser_same_locally_and_on_dask(config, optimum, dask_executor):
    a, b = optimum, optimize(config, executor=dask_executor)
    assert a.x == b.x and a.cost == b.cost and a.nfev == b.nfev


@pytest.mark.parametrize("text, match", [
    ("[nope]\n", "unknown key 'nope'"),
    ("[grid]\n\"machine.outer.gear_ratio\" = 5\n", "expected a non-empty list"),
    ("[grid]\n\"gain.kp\" = [1]\n", "parameter 'gain.kp' is unknown"),
    ("[scenarios]\nstep = false\n", "no runs"),
    ("[random]\n\"controller.r\" = [0.1, 1]\n", "the number of samples"),
    ("[goals]\nmax_torque = 3\n", "unknown key 'max_torque'"),
])
def test_config_errors(text, match):
    with pytest.raises(InputError, match=match):
        load_sweep_config(text=text)


def test_example_config_parses():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "sweep_gear_ratio.toml"
    c = load_sweep_config(path)
    assert len(design_table(c)) == 3 * 3 * 3 * 2
    assert c.maneuvers == ("barrel-roll",)


def test_cli_parsers(tmp_path, capsys):
    import argparse
    import json

    from spheresim.bench import add_bench_parser
    from spheresim.pipeline.sweep import add_sweep_parser

    cfg = tmp_path / "s.toml"
    cfg.write_text('[base]\ncontroller = "lqr"\n[grid]\n"machine.inner.gear_ratio" = [25, 31]\n'
                   '[scenarios]\nstep = { duration_s = 1.5, step_times_s = [0.1, 0.1, 0.1] }\n')
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command", required=True)
    add_sweep_parser(sub)
    add_bench_parser(sub)
    args = p.parse_args(["sweep", str(cfg), "--out", str(tmp_path / "out"), "--json"])
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["designs"] == 2 and summary["executor"] == "local"
    assert (tmp_path / "out" / "designs.csv").exists()
    args = p.parse_args(["bench", "--quick", "--json"])
    assert args.quick and args.json and args.func.__name__ == "_cmd_bench"


def test_the_example_configs_load_and_the_optimize_one_optimises_a_design_column():
    from pathlib import Path

    bench = Path(__file__).parents[1] / "benchmarks"
    load_sweep_config(bench / "sweep_gear_ratio.toml")
    c = load_sweep_config(bench / "optimize_gear_ratio.toml")
    assert c.objective == "max_rms_tracking_error_deg"
    assert set(c.bounds) == {f"machine.{a}.gear_ratio" for a in ("outer", "middle", "inner")}
    # the as-built ratios (58 / 43 / 31, docs/machines.md) lie inside the bounds searched
    for a, n in zip(("outer", "middle", "inner"), (58, 43, 31), strict=True):
        lo, hi = c.bounds[f"machine.{a}.gear_ratio"]
        assert lo < n < hi


def test_sweep_cli_table_is_not_cut_and_says_when_no_parquet_is_written(tmp_path, capsys,
                                                                        monkeypatch):
    import sys

    from spheresim.cli import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text('[base]\nmachine = "as-built"\ncontroller = "pole-placement"\n'
                   '[grid]\n"machine.outer.gear_ratio" = [50.0, 60.0]\n'
                   '"machine.middle.gear_ratio" = [43.0]\n[scenarios]\n'
                   'step = { step_times_s = [0.5, 0.3, 0.1], amplitude_rad = [0.1, 0.1, 0.1], '
                   'duration_s = 1.0 }\n')
    for name in ("pyarrow", "pyarrow.parquet"):
        monkeypatch.setitem(sys.modules, name, None)  # as without the [sweep] extra
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    for header in ("machine.outer.gear_ratio", "machine.middle.gear_ratio", "torque margin",
                   "settling (s)"):
        assert header in out
    assert "…" not in out
    assert "no .parquet written" in out and "spheresim[sweep]" in out
    assert not list((tmp_path / "s").glob("*.parquet"))
    assert (tmp_path / "s" / "designs.csv").exists()
