"""The prepared GPU script runs every section (small, on the CPU), so it works the day a GPU is lent."""

import json

from benchmarks import bench_gpu


def test_the_smoke_run_measures_every_section_and_writes_its_rows(tmp_path, capsys):
    out = tmp_path / "gpu.json"
    assert bench_gpu.main(["--smoke", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [row["design"] for row in result["env"]] == ["paper-4"]
    assert result["env"][0]["env"] > 0 and result["env"][0]["physics"] > 0
    (run,) = result["dagger"]
    assert run["env_steps"] >= 256 and 0.0 <= run["success"] <= 1.0
    assert "## DAgger student on cavity-12" in capsys.readouterr().out


def test_without_a_gpu_cuda_is_refused_with_the_reason(capsys, monkeypatch):
    monkeypatch.setattr(bench_gpu.torch.cuda, "is_available", lambda: False)
    assert bench_gpu.main(["--device", "cuda"]) == 2
    assert "sees no CUDA device" in capsys.readouterr().err
