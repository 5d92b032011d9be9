"""The command line's own flags: version, overrides anywhere, -q / -v, TQDM_DISABLE, run.log."""
import re
from importlib.metadata import version

import pytest
import yaml

from fgslam.cli import main, parse_args
from fgslam.config import load_config
from fgslam.console import QUIET, progress_enabled, stage


def test_version_prints_the_installed_distribution(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"fgslam {version('fgslam')}"


def test_overrides_may_come_before_between_and_after_flags():
    args = parse_args(["run", "a.b=1", "--config", "tum", "c=2", "--frames", "0:5", "d.e=x", "-q"])
    assert args.overrides == ["a.b=1", "c=2", "d.e=x"]
    assert args.config == "tum" and args.frames == "0:5" and args.verbosity == QUIET


def test_unknown_flags_and_stray_words_are_still_rejected(capsys):
    for argv in (["run", "--config", "tum", "--nope"], ["run", "a=1", "--frames", "0:5", "stray"],
                 ["eval", "DIR", "a=1"]):
        with pytest.raises(SystemExit) as exit_info:
            parse_args(argv)
        assert exit_info.value.code == 2
        assert "unrecognized arguments" in capsys.readouterr().err
    assert main(["run", "--frames", "0:5", "stray"]) == 2
    assert "override 'stray': expected key=value" in capsys.readouterr().err


def test_tqdm_disable_is_honoured(monkeypatch, capfd):
    monkeypatch.setenv("TQDM_DISABLE", "1")
    assert not progress_enabled(True)
    monkeypatch.setenv("TQDM_DISABLE", "0")
    assert progress_enabled(True) and not progress_enabled(False)
    with stage("refinement", progress_enabled(True), total=3) as s:
        for _ in s.each(range(3)):
            pass
    assert "refinement" in capfd.readouterr().err and s.bar.n == 3


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from fgslam.data.synth import generate
    return generate(tmp_path_factory.mktemp("cli") / "scene", frames=12, size=(96, 72), seed=3)


def _run(scene, out, *flags):
    return main(["run", "tracking.warmup=4", "--config", "synthetic", "--data", str(scene), "--out", str(out),
                 "--tracking-only", "viz.rerun=off", *flags])


def test_quiet_run_prints_the_result_only_and_writes_run_log(scene, tmp_path, capfd, monkeypatch):
    monkeypatch.chdir(scene.parent)
    assert _run(scene.name, "q", "-q") == 0           # relative paths, as a user types them
    out, err = capfd.readouterr()
    assert err == ""                                   # no bars, no stage lines
    assert out.startswith("done: 12 frames")
    run_dir = scene.parent / "q"
    log = (run_dir / "run.log").read_text()
    for line in ("frame loop: 12 frames", "non-keyframe poses: ", "eval trajectory: ", "done: 12 frames"):
        assert line in log, line
    saved = load_config(None, [f"data.path={scene}"])  # the saved config holds absolute paths ...
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert cfg["data"]["path"] == saved["data"]["path"] == str(scene) and cfg["out"] == str(run_dir)
    monkeypatch.chdir(tmp_path)                        # ... so eval works from anywhere
    assert main(["eval", str(run_dir), "-q"]) == 0
    assert "| ATE RMSE (all frames) |" in capfd.readouterr().out


def test_verbose_run_shows_each_stage_with_its_time(scene, tmp_path, capfd):
    assert _run(scene, tmp_path / "v", "-v", "tracking.nonkeyframes=interpolate") == 0
    err = capfd.readouterr().err
    assert "slam: 100%" in err                         # the frame loop's bar
    for stage_name in ("final BA", "non-keyframe poses", "eval trajectory"):
        assert re.search(rf"^{stage_name}: \d+\.\d s", err, re.M), stage_name
