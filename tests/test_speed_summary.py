"""benchmarks/speed_summary.py reads its figures from benchmark files, never from its own text: on a folder of made-up
files it reports exactly those files' numbers, picks the best of several, and derives the table estimate from them."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load(tmp_path: Path):
    spec = importlib.util.spec_from_file_location("speed_summary", ROOT / "benchmarks" / "speed_summary.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.ROOT, mod.RESULTS = tmp_path, tmp_path / "benchmarks" / "results"
    return mod


def machine(date: str, kind: str = "NVIDIA H100 80GB HBM3") -> dict:
    return {"backend": "gpu", "date_utc": date, "device_kind": kind}


def test_speed_json_is_read_off_the_benchmark_files(tmp_path):
    mod = load(tmp_path)
    a, b = mod.RESULTS / "a", mod.RESULTS / "b"
    a.mkdir(parents=True)
    b.mkdir()
    (a / "gpu.txt").write_text("GPU 0: NVIDIA H200 (UUID: x)\n")
    (a / "log.txt").write_text("[lowering] pretrain cell batch 32: einsum 400.0, xla 250.0 steps/s (xla/einsum 0.62)\n"
                               "[lowering] pretrain cell batch 256: einsum 100.0, xla 150.0 steps/s (xla/einsum 1.5)\n"
                               "[lowering] pretrain diffuser batch 256: einsum 900.0, xla 1.0 steps/s\n")
    (a / "adapt_gpu.json").write_text(json.dumps({
        "machine": machine("2026-01-02"), "device_kind": "NVIDIA H200", "command": "adapt a", "setting": {"segments_per_user_per_step": 64},
        "table": [{"users": 1024, "variant": "v", "seconds_for_paper_n_adapt": 300.0}, {"users": 1, "variant": "v", "seconds_for_paper_n_adapt": 1.0}]}))
    (b / "adapt_b32.json").write_text(json.dumps({
        "machine": machine("2026-01-03"), "device_kind": "NVIDIA H100", "command": "adapt b", "setting": {"segments_per_user_per_step": 64},
        "table": [{"users": 1024, "variant": "w", "seconds_for_paper_n_adapt": 200.0}]}))
    for name, rate in (("rollout_gpu.json", 1000.0), ("rollout_x.json", 2000.0)):
        (b / name).write_text(json.dumps({
            "machine": machine("2026-01-04"), "command": f"rollout {name}",
            "config": {"episodes": 100, "steps": 1000, "replan_every": 1, "sampling_steps": 20},
            "vectorised": {"env_steps_per_s": rate, "run_s": 100_000 / rate, "compile": {"total_s": 9.0}}}))
    out = mod.main()["targets"]
    pre = out["pretrain_segments_per_s"]
    assert (pre["value"], pre["batch"], pre["lowering"], pre["device"]) == (38_400.0, 256, "xla", "NVIDIA H200")  # 256 × 150 > 32 × 400
    assert out["pretrain_paper_budget_s"]["value"] == 32_000_000 / 38_400.0
    assert (out["inversion_1024_users_s"]["value"], out["inversion_1024_users_s"]["source"]) == (200.0, "benchmarks/results/b/adapt_b32.json")
    assert out["eval_env_steps_per_s"]["value"] == 2000.0 and out["eval_100x1000_s"]["value"] == 50.0
    assert out["eval_100x1000_s"]["latency_floor"] == {"sequential_unet_calls": 20_000, "ms_per_sequential_call": 2.5,
                                                       "ms_per_call_for_target": 1.5}
    est = out["table_estimate_gpu_min"]["per_dataset"]
    assert est["pretrain_min"] == 32_000_000 / 38_400.0 / 60
    assert est["inversion_min"] == 4 * 5 * 200.0 / 1024 / 60
    assert est["evaluation_min"] == 6 * 4 * 5 * 100 * 1000 / 2000.0 / 60
    assert out["table_estimate_gpu_min"]["value"] == 6 * sum(est.values())
    assert [k for k, v in out.items() if v["met"]] == []
    assert json.loads((mod.RESULTS / "speed.json").read_text())["targets"] == out


def test_a_target_without_a_file_says_not_measured(tmp_path):
    mod = load(tmp_path)
    mod.RESULTS.mkdir(parents=True)
    out = mod.main()["targets"]
    assert all(v["status"] == "not measured" and v["met"] is None for v in out.values())


def test_pretraining_from_pretrain_scale_needs_its_quality_to_count_as_met(tmp_path):
    """A pretrain_scale.json row faster than any log line is the figure; above the target it is met only if the same
    (batch, dtype) kept the held-out loss within 2 % (a fast row whose quality failed is not met)."""
    mod = load(tmp_path)
    c = mod.RESULTS / "c"
    c.mkdir(parents=True)

    def write(within):
        (c / "pretrain_scale.json").write_text(json.dumps({
            "machine": machine("2026-01-05"), "device_kind": "NVIDIA H100 80GB HBM3", "command": "scale c", "model": {"name": "cell"},
            "throughput": {"b32-float32": {"batch": 32, "dtype": "float32", "steps_per_s": 400.0, "segments_per_s": 12_800.0},
                           "b1024-bfloat16": {"batch": 1024, "dtype": "bfloat16", "steps_per_s": 250.0, "segments_per_s": 256_000.0}},
            "quality": {"reference": {"batch": 32, "dtype": "float32"},
                        "b1024-bfloat16": {"batch": 1024, "dtype": "bfloat16", "within_2_percent": within}}}))
        return mod.main()["targets"]["pretrain_segments_per_s"]

    ok = write(True)
    assert (ok["value"], ok["batch"], ok["dtype"], ok["source"], ok["met"]) == (256_000.0, 1024, "bfloat16", "benchmarks/results/c/pretrain_scale.json", True)
    assert write(False)["met"] is False
