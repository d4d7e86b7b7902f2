"""rocketland replay: the file is written with the expected frames and size, frames change,
the live flight equals the replayed one, the drawing follows the state, and bad input is
refused before any work."""

from __future__ import annotations

import numpy as np
import pytest

from rocketland import evaluation, replay
from rocketland.cli import main

TINY = ["--stride", "40", "--size", "240x160", "--fps", "5", "--quiet"]


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    result = evaluation.evaluate(["sd3-dagger"], evaluation.evaluation_cases(2, seed=0), seed=0, progress=False,
                                 optimal=[np.nan, np.nan])
    evaluation.write_results(result, out)
    return out


def _gif_frames(path):
    import imageio.v3 as iio

    return iio.imread(path, index=None)


def _assert_frames_change(frames):
    for a, b in zip(frames[:-1], frames[1:], strict=True):
        assert np.any(a != b)


def test_gif_from_results_has_the_expected_frames_and_size(results_dir, tmp_path):
    out = tmp_path / "landing.gif"
    assert main(["replay", "--results", str(results_dir), "--case", "1", "--out", str(out), *TINY]) == 0
    flight = replay.flight_from_results(results_dir, 1)
    frames = _gif_frames(out)
    expected = replay.expected_frame_count(len(flight.time), 40, 5, 1.5, ".gif")
    assert expected == len(range(0, len(flight.time), 40)) + 1 >= 7
    assert frames.shape == (expected, 160, 240, 3)
    _assert_frames_change(frames)


def test_mp4_holds_the_last_frame_and_has_the_expected_size(results_dir, tmp_path):
    import imageio.v2 as imageio

    out = tmp_path / "landing.mp4"
    assert main(["replay", "--results", str(results_dir), "--controller", "sd3-dagger", "--case", "0",
                 "--out", str(out), "--hold", "1", *TINY]) == 0
    flight = replay.flight_from_results(results_dir, 0, "sd3-dagger")
    reader = imageio.get_reader(out, format="FFMPEG")
    try:
        frames = [reader.get_data(k) for k in range(reader.count_frames())]
        assert reader.get_meta_data()["fps"] == 5
    finally:
        reader.close()
    drawn = len(replay.frame_indices(len(flight.time), 40))
    assert len(frames) == replay.expected_frame_count(len(flight.time), 40, 5, 1.0, ".mp4") == drawn + 5
    assert frames[0].shape == (160, 240, 3)
    _assert_frames_change(frames[:drawn])
    assert not out.with_name(".landing.mp4").exists() and len(list(tmp_path.iterdir())) == 1  # no temp left


def test_flying_now_with_a_seed_draws_the_same_landing_as_the_results(results_dir, tmp_path):
    replayed, flown = tmp_path / "replayed.gif", tmp_path / "flown.gif"
    assert main(["replay", "--results", str(results_dir), "--case", "1", "--out", str(replayed), *TINY]) == 0
    assert main(["replay", "--controller", "sd3-dagger", "--seed", "0", "--case", "1", "--out", str(flown), *TINY]) == 0
    assert flown.read_bytes() == replayed.read_bytes()


def test_the_drawing_follows_attitude_throttle_and_gimbal(results_dir):
    flight = replay.flight_from_results(results_dir, 0)
    r = replay.Renderer(flight, (240, 160))
    i = 5  # high up: the plume is not cut at the ground
    quads, _, cones = r.rocket_polygons(i)
    # body axis on screen: nose ring centre minus nozzle ring centre, undone from glyph scaling
    tail = np.mean([q[0] for q in quads[:-1]], axis=0)
    nose = np.mean([q[3] for q in quads[:-1]], axis=0)
    axis_plot = (nose - tail) / (r.glyph * r.enlarge)
    x_b = replay._body_axes(flight.state[i, 6:9])[:, 0]
    np.testing.assert_allclose(axis_plot, -x_b[[0, 2, 1]] * r.vehicle.length, atol=1e-9)

    def plume(action):
        flight.action[i] = action
        tip = r.rocket_polygons(i)[2][0][2] - r._to_plot(flight.state[i, 0:3])
        return tip / (r.glyph * r.enlarge)

    full, low, gimballed = plume([1, 0, 0]), plume([-1, 0, 0]), plume([1, 1, 0])
    assert np.linalg.norm(full) == pytest.approx(3 * np.linalg.norm(low))  # 750 vs 250 kN
    angle = np.degrees(np.arccos(full @ gimballed / np.linalg.norm(full) / np.linalg.norm(gimballed)))
    assert angle == pytest.approx(10.0, abs=1e-6)  # the 10 deg gimbal limit
    text, color = r.verdict_text()
    assert "C1\\ met" in text and color == "tab:green"
    assert "altitude" in r.telemetry_text(i) and "propellant" in r.telemetry_text(i)
    r.close()


def test_bad_input_is_refused_before_any_work(results_dir, tmp_path, capsys):
    def error(*argv):
        assert main(["replay", *argv]) == 2
        return capsys.readouterr().err

    out = str(tmp_path / "x.gif")
    res = ["--results", str(results_dir)]
    assert "must end in .mp4 or .gif" in error(*res, "--out", str(tmp_path / "x.avi"))
    assert "--case must be an integer in [0, 1]" in error(*res, "--case", "2", "--out", out)
    assert "allowed: sd3-dagger" in error(*res, "--controller", "gfold", "--out", out)
    assert "--seed applies when flying now" in error(*res, "--seed", "3", "--out", out)
    assert "--fps must be an integer in [1, 60]" in error(*res, "--fps", "0", "--out", out)
    assert "--stride must be an integer in [1, 100]" in error(*res, "--stride", "0", "--out", out)
    assert "even integer in [160, 1920]" in error(*res, "--size", "241x160", "--out", out)
    assert "WIDTHxHEIGHT" in error(*res, "--size", "big", "--out", out)
    assert "give --results DIR, --controller NAME or --policy PATH" in error("--out", out)
    assert "unknown controller" in error("--controller", "nope", "--out", out)
    assert "does not exist" in error("--results", str(tmp_path / "none"), "--out", out)
    assert not list(tmp_path.iterdir())
    (tmp_path / "x.gif").write_bytes(b"keep")
    assert "exists; pass --force" in error(*res, "--out", out)
    assert (tmp_path / "x.gif").read_bytes() == b"keep"
