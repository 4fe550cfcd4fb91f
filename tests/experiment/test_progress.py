"""Training progress: plain lines when not on a terminal, nothing at all when quiet."""

from rich.console import Console

from tunekit.experiment.progress import TrainingProgress


def _run(capsys, **kwargs) -> str:
    with TrainingProgress(100, "env steps", console=Console(stderr=True, force_terminal=False), log_every_s=0, **kwargs) as bar:
        bar.update(40, success_rate=0.5, mean_steps=12.0, steps_per_s=1000)
    return capsys.readouterr().err


def test_off_a_terminal_progress_is_printed_as_plain_lines(capsys, monkeypatch):
    monkeypatch.delenv("TUNEKIT_QUIET", raising=False)
    err = _run(capsys)
    assert "[tunekit] 40/100 env steps  test success 50%  mean steps 12.0  1,000 env-steps/s" in err


def test_tunekit_quiet_silences_progress(capsys, monkeypatch):
    monkeypatch.setenv("TUNEKIT_QUIET", "1")
    assert _run(capsys) == ""
    monkeypatch.setenv("TUNEKIT_QUIET", "0")
    assert "[tunekit]" in _run(capsys)
