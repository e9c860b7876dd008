"""Animations of runs (studies/figures/animate.py, ``ttavo simulate --animate``): a 5 s
scenario rendered, its frame count and size; bad paths as one-line errors, before any
simulation; no rendering code touched by a run that does not ask for it."""

from __future__ import annotations

import itertools
import sys

import numpy as np
import pytest
from matplotlib import animation
from PIL import Image

from ttavo_jax.cli.main import main
from ttavo_jax.io.trajectory import load_trajectory
from ttavo_jax.studies.figures import animate

FIVE_SECONDS = """\
planner = "tta-vo"
[scenario]
duration = 5.0
dt = 0.1
[usv]
position = [0.0, 0.0, 0.0]
[hrov]
position = [0.0, 0.0, -15.0]
route = [[0.0, 0.0], [30.0, 0.0]]
speed = 1.2
[[obstacle]]
length = 6.0
beam = 3.0
draft = 1.5
speed = 0.6
heading_deg = 180.0
position = [20.0, 0.0, 0.0]
[[obstacle]]
length = 4.0
beam = 2.0
draft = 1.0
speed = 0.5
heading_deg = 90.0
position = [15.0, -10.0, 0.0]
"""


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """``ttavo simulate five.toml --animate run.gif``: (exit code, folder)."""
    tmp = tmp_path_factory.mktemp("animate")
    (tmp / "five.toml").write_text(FIVE_SECONDS)
    argv = [str(tmp / "five.toml"), "--out", str(tmp / "run.npz")]
    code = main(["simulate", *argv, "--animate", str(tmp / "run.gif")])
    return code, tmp


@pytest.mark.slow
def test_five_second_run_renders_its_frames(rendered):
    code, tmp = rendered
    assert code == 0
    traj = load_trajectory(tmp / "run.npz")
    steps = animate.frame_steps(traj["t"])
    assert steps[0] == 0 and steps[-1] == len(traj["t"]) - 1
    assert np.all(np.diff(traj["t"][steps][:-1]) == pytest.approx(1.0))  # every 1 s
    with Image.open(tmp / "run.gif") as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == len(steps) == 6  # t = 0, 1, 2, 3, 4 and 4.9 s
        assert gif.size[0] < 400  # low resolution
    size = (tmp / "run.gif").stat().st_size
    # Small: 120 s (121 frames) at this rate stays near 1 MB.
    assert 1_000 < size < 120_000
    assert size / len(steps) * 121 < 1.5e6


def test_frames_are_subsampled_and_capped():
    t = np.arange(1200) * 0.1  # 120 s
    assert len(animate.frame_steps(t)) == 121
    assert len(animate.frame_steps(np.arange(20_000) * 0.1)) <= animate.MAX_FRAMES
    assert list(animate.frame_steps(np.arange(3) * 0.1)) == [0, 2]


def test_two_panels_share_the_frames(rendered):
    _, tmp = rendered
    traj = load_trajectory(tmp / "run.npz")
    data = animate.animation_bytes([("planner", traj), ("reference", traj)], "gif")
    out = tmp / "two.gif"
    out.write_bytes(data)
    with Image.open(out) as gif:
        assert gif.n_frames == len(animate.frame_steps(traj["t"]))
        one = Image.open(tmp / "run.gif")
        assert gif.size[0] > 1.8 * one.size[0]  # side by side


@pytest.mark.parametrize(
    "name, message",
    [
        ("run.avi", "--animate: unsupported animation format 'avi' (gif, or mp4)"),
        ("run", "--animate: unsupported animation format '' (gif, or mp4)"),
        ("missing/run.gif", "--animate: directory "),
    ],
)
def test_bad_animation_paths_are_one_line_before_simulating(
    tmp_path, capsys, name, message
):
    (tmp_path / "five.toml").write_text(FIVE_SECONDS)
    out = tmp_path / "run.npz"
    argv = [str(tmp_path / "five.toml"), "--out", str(out)]
    code = main(["simulate", *argv, "--animate", str(tmp_path / name)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith(f"error: {tmp_path / name}: ") and message in err
    assert not out.exists()  # nothing was simulated


def test_animation_path_is_not_another_output(tmp_path, capsys):
    (tmp_path / "five.toml").write_text(FIVE_SECONDS)
    out = tmp_path / "run.gif"
    argv = [str(tmp_path / "five.toml"), "--out", str(out), "--animate", str(out)]
    assert main(["simulate", *argv]) == 2
    assert "--animate: same path as --out" in capsys.readouterr().err


@pytest.mark.skipif(
    animation.writers.is_available("ffmpeg"), reason="ffmpeg is installed here"
)
def test_mp4_without_ffmpeg_is_one_line(tmp_path, capsys):
    (tmp_path / "five.toml").write_text(FIVE_SECONDS)
    argv = [str(tmp_path / "five.toml"), "--animate", str(tmp_path / "run.mp4")]
    assert main(["simulate", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mp4 needs ffmpeg, which is not installed" in err


def test_a_run_without_animate_never_imports_the_renderer(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setitem(sys.modules, "ttavo_jax.studies.figures.animate", None)
    (tmp_path / "five.toml").write_text(FIVE_SECONDS)
    argv = [str(tmp_path / "five.toml"), "--out", str(tmp_path / "r.npz")]
    assert main(["simulate", *argv]) == 0
    assert "animation" not in capsys.readouterr().out


def test_the_sweep_report_writes_the_bytes_an_animation_maker_returns(tmp_path):
    """The report's figure makers may return encoded files (the avoidability
    section's animations) besides Figures; write_report writes them as they are."""
    from test_report import synthetic_inputs

    from ttavo_jax.studies.sweep import avoid as sweep_avoid
    from ttavo_jax.studies.sweep import report

    data = b"GIF89a not really"
    key = f"{sweep_avoid.ANIMATION_KEY}7"

    def maker(inputs, stats):
        return {key: ("avoid_failure_7.gif", lambda: data)}

    report.write_report(tmp_path, synthetic_inputs(), figures=[*report.FIGURES, maker])
    assert (tmp_path / "avoid_failure_7.gif").read_bytes() == data
    assert (tmp_path / "safe_rate.png").stat().st_size > 1000


def test_frames_show_the_moving_artists(rendered):
    """Blitting draws the vessels, the USV and the clock on every frame: frames
    differ from one another and from the bare background."""
    _, tmp = rendered
    traj = load_trajectory(tmp / "run.npz")
    frames = list(animate.encounter_frames([("planner", traj)]))
    assert len(frames) == len(animate.frame_steps(traj["t"]))
    assert frames[0].shape[-1] == 4 and frames[0].dtype == np.uint8
    assert all(not np.array_equal(a, b) for a, b in itertools.pairwise(frames))


@pytest.mark.skipif(
    not animation.writers.is_available("ffmpeg"), reason="ffmpeg is not installed"
)
def test_mp4_with_ffmpeg(rendered):
    _, tmp = rendered
    traj = load_trajectory(tmp / "run.npz")
    data = animate.animation_bytes([("planner", traj)], "mp4")
    assert data[4:8] == b"ftyp" and len(data) > 1_000
