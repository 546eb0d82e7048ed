"""``worm-cosim animate``: the frames drawn from a results.csv written by hand.

The geometry is checked on the frame-geometry function (where the boxes and actuators are, in
metres), not on pixels; the GIF is read back with Pillow for its frame count.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fmus.worm_dynamics.variables import TABLE as BODY
from orchestrator import animate as anim
from orchestrator.animate import (CASING_FRACTION, STUCK, SLIDING, detect_body, frame_geometry, frame_times,
                                  frames, friction_colour, friction_fraction, read_crawl, row_at)
from orchestrator.cli import main
from orchestrator.errors import CosimError


def write_results(folder: Path, columns, rows, summary=None) -> Path:
    """A results.csv as the recorder writes it (``time`` then ``component.variable``), and summary.json."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = [",".join(["time"] + list(columns))] + [",".join(repr(float(v)) for v in r) for r in rows]
    (folder / "results.csv").write_text("\n".join(lines) + "\n")
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary))
    return folder


# three rows of a 2-mass crawl, chosen by hand: m1 stuck then sliding, m2 the other way round
TWO = ["worm_dynamics.x1", "worm_dynamics.x2", "worm_dynamics.stuck1", "worm_dynamics.stuck2",
       "pneumatics.p_rear", "pneumatics.p_central", "pneumatics.p_front"]
TWO_ROWS = [  # time, x1, x2, stuck1, stuck2, p_rear, p_central, p_front
    (0.0, 0.00, 0.00, 1, 1, 0.0, 0.0, 0.0),
    (0.5, 0.00, 0.03, 1, 0, 8000.0, 20000.0, 0.0),
    (1.0, 0.02, 0.03, 0, 1, 0.0, 10000.0, 4000.0),
]


@pytest.fixture
def two(tmp_path):
    return write_results(tmp_path / "two", TWO, TWO_ROWS,
                         {"scenario": "hand", "components": {"worm_dynamics": {"parameters": {"body_length": 0.2}}}})


def test_boxes_sit_where_the_positions_say_with_m2_a_body_length_ahead(two):
    crawl = read_crawl(two)
    assert (crawl.body, crawl.n, crawl.body_length) == ("worm_dynamics", 2, 0.2)
    half = 0.5 * CASING_FRACTION * 0.2
    for row, (_, x1, x2, *_rest) in enumerate(TWO_ROWS):
        f = frame_geometry(crawl, row, width=1.0)
        c1, c2 = x1, x2 + 0.2  # m2 sits body_length ahead of m1 at rest
        assert f.boxes[0] == pytest.approx((c1 - half, c1 + half), abs=1e-12)
        assert f.boxes[1] == pytest.approx((c2 - half, c2 + half), abs=1e-12)
        (left, right, _), = f.actuators  # the actuator fills the gap: its length is the current one
        assert (left, right) == pytest.approx((c1 + half, c2 - half), abs=1e-12)
        assert right - left == pytest.approx(0.2 - 2 * half + (x2 - x1), abs=1e-12)
        mid = 0.5 * (c1 - half + c2 + half)  # the camera follows the worm
        assert f.view == pytest.approx((mid - 0.5, mid + 0.5), abs=1e-12)


def test_inflation_friction_and_distance_of_each_row(two):
    crawl = read_crawl(two)
    assert crawl.friction_source == "stuck" and crawl.link_source == "pneumatics.p_central"
    f = [frame_geometry(crawl, r, 1.0) for r in range(3)]
    assert [a[0][2] for a in (x.actuators for x in f)] == pytest.approx([0.0, 1.0, 0.5])  # p / largest p
    assert [x.anchors for x in f] == [pytest.approx([0, 0]), pytest.approx([1, 0]), pytest.approx([0, 0.5])]
    assert [x.friction for x in f] == [[1, 1], [1, 0], [0, 1]]
    # no x_cm recorded and no masses in the summary: the mean of x1 and x2 from the first row
    assert [x.distance for x in f] == pytest.approx([0.0, 0.015, 0.025])
    assert [x.time for x in f] == [0.0, 0.5, 1.0]


def test_without_a_summary_the_body_length_is_the_models_default(tmp_path):
    crawl = read_crawl(write_results(tmp_path / "r", TWO, TWO_ROWS))
    f = frame_geometry(crawl, 0, 1.0)
    assert 0.5 * (f.boxes[1][0] + f.boxes[1][1]) == pytest.approx(BODY["body_length"].start)


def test_frames_take_the_last_row_at_or_before_each_frame_time(two):
    assert len(frame_times(0.0, 2.0, fps=10, speed=1)) == 21  # both ends included
    assert len(frame_times(0.0, 2.0, fps=10, speed=2)) == 11
    assert frame_times(0.0, 75.0, fps=20, speed=1)[-1] == pytest.approx(75.0)
    crawl = read_crawl(two)
    assert [row_at(crawl, t) for t in (0.0, 0.49, 0.5, 0.99, 1.0, 7.0)] == [0, 0, 1, 1, 2, 2]
    clip = frames(crawl, fps=4, speed=1)
    assert [f.time for f in clip] == [0.0, 0.25, 0.5, 0.75, 1.0]  # the clip's clock
    assert [f.boxes for f in clip] == [frame_geometry(crawl, r, 1.0).boxes for r in (0, 0, 1, 1, 2)]
    assert all(f.view[1] - f.view[0] == pytest.approx(clip[0].view[1] - clip[0].view[0]) for f in clip)
    late = frames(crawl, fps=2, speed=1, start=0.5)
    assert [f.distance for f in late] == pytest.approx([0.0, 0.01])  # from the first animated frame


def test_n_is_detected_from_the_columns_for_2_and_a_synthetic_5_mass_body(tmp_path):
    assert detect_body(["time", "controller.f_a", "worm_dynamics.x1", "worm_dynamics.x2"]) == ("worm_dynamics", 2)
    assert detect_body(["time", "b.x1", "b.x2", "b.x4"]) == ("b", 2)  # x3 missing: two masses
    n = 5
    cols = (["probe.x1"]  # a component with x1 but no x2 is not the body
            + [f"worm_dynamics_n5.x{i}" for i in range(1, n + 1)]
            + [f"worm_dynamics_n5.stuck{i}" for i in range(1, n + 1)]
            + [f"controller{j}.f_a{j}" for j in range(1, n)])
    x = np.array([0.0, 0.01, 0.02, 0.03, 0.04])
    rows = [[0.0, 9.0] + list(x) + [1, 0, 1, 0, 1] + [1.0, 2.0, 3.0, 4.0],
            [0.1, 9.0] + list(x + 0.05) + [0, 1, 0, 1, 0] + [4.0, 3.0, 2.0, 1.0]]
    crawl = read_crawl(write_results(tmp_path / "n5", cols, rows,
                                     {"components": {"worm_dynamics_n5": {"parameters": {"body_length": 0.1}}}}))
    assert (crawl.body, crawl.n, crawl.link_source.count(",")) == ("worm_dynamics_n5", 5, 3)
    f = frame_geometry(crawl, 1, 1.0)
    centres = [0.5 * (a + b) for a, b in f.boxes]
    assert centres == pytest.approx(x + 0.05 + 0.1 * np.arange(n))  # m_i at x_i + (i - 1) body_length
    assert [a[2] for a in f.actuators] == pytest.approx([1.0, 0.75, 0.5, 0.25])  # f_a_j / largest f_a
    assert all(a[0] == b[1] and a[1] == c[0] for a, b, c in zip(f.actuators, f.boxes, f.boxes[1:]))
    assert f.friction == [0, 1, 0, 1, 0] and f.anchors is None


def test_friction_colour_maps_low_to_sliding_and_high_to_stuck():
    assert friction_colour(0.0) == pytest.approx(SLIDING)
    assert friction_colour(1.0) == pytest.approx(STUCK)
    assert friction_colour(0.5) == pytest.approx([0.5 * (a + b) for a, b in zip(SLIDING, STUCK)])
    assert friction_colour(-3) == pytest.approx(SLIDING) and friction_colour(7) == pytest.approx(STUCK)
    assert friction_fraction(np.array([0.1, 0.55, 1.0]), 0.1, 1.0) == pytest.approx([0.0, 0.5, 1.0])
    assert friction_fraction(np.array([0.3, 0.3]), 0.3, 0.3) == pytest.approx([1.0, 1.0])  # constant > 0: "high"


def test_mu_colours_the_casings_without_stuck_and_for_the_paper_friction_law(tmp_path):
    cols = ["worm_dynamics.x1", "worm_dynamics.x2", "controller.f_a", "controller.mu1", "controller.mu2"]
    rows = [(0.0, 0, 0, 19.0, 1.0, 0.1), (0.1, 0, 0.01, 38.0, 0.1, 0.55)]
    crawl = read_crawl(write_results(tmp_path / "ff", cols, rows))
    assert crawl.friction_source == "mu" and crawl.link_source == "controller.f_a"
    assert frame_geometry(crawl, 0, 1.0).friction == pytest.approx([1.0, 0.0])  # lowest mu 0.1, highest 1
    assert frame_geometry(crawl, 1, 1.0).friction == pytest.approx([0.0, 0.5])
    assert [frame_geometry(crawl, r, 1.0).actuators[0][2] for r in (0, 1)] == pytest.approx([0.5, 1.0])
    # stuck recorded, but the paper's law never sticks: its mu is what shows the gait
    both = write_results(tmp_path / "paper", cols + ["worm_dynamics.stuck1", "worm_dynamics.stuck2"],
                         [r + (0, 0) for r in rows],
                         {"components": {"worm_dynamics": {"parameters": {"friction_model": 1}}}})
    assert read_crawl(both).friction_source == "mu"


@pytest.mark.parametrize("columns, message", [
    (["controller.f_a", "worm_dynamics.x1"],
     "no body to draw: no component has both an x1 and an x2 column (components: controller, worm_dynamics)"),
    (["worm_dynamics.x1", "worm_dynamics.x2", "worm_dynamics.stuck1", "pneumatics.f_a"],
     "no friction state to colour the casings: needs worm_dynamics.stuck1..stuck2 or mu1..mu2 columns "
     "(missing: stuck2, mu1, mu2)"),
    (["worm_dynamics.x1", "worm_dynamics.x2", "worm_dynamics.stuck1", "worm_dynamics.stuck2"],
     "no signal for the actuators' inflation: needs a chamber pressure or a force column for each of the 1 "
     "actuator(s) (missing: p_central, f_a)"),
])
def test_missing_columns_are_one_line_errors_naming_the_file_and_what_is_missing(tmp_path, capsys, columns,
                                                                                  message):
    folder = write_results(tmp_path / "bad", columns, [[0.0] + [0.0] * len(columns)])
    with pytest.raises(CosimError, match="missing|no component") as exc:
        read_crawl(folder)
    assert str(exc.value) == f"{folder / 'results.csv'}: {message}"
    assert main(["animate", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err == f"worm-cosim animate: error: {folder / 'results.csv'}: {message}\n"
    assert not (folder / "crawl.gif").exists()


def test_a_position_that_is_not_finite_is_named_with_its_time(tmp_path):
    rows = [list(r) for r in TWO_ROWS]
    rows[2][2] = float("nan")  # x2 at t = 1 s
    rows[1][6] = float("nan")  # a NaN pressure is drawn as deflated, not an error
    folder = write_results(tmp_path / "nan", TWO, rows)
    crawl = read_crawl(folder)
    with pytest.raises(CosimError) as exc:
        frames(crawl, fps=2)
    assert str(exc.value) == (f"{folder / 'results.csv'}: worm_dynamics.x2 is not finite at t = 1 s (the run "
                              f"diverged there?); animate up to it with --stop")
    assert [f.actuators[0][2] for f in frames(crawl, fps=2, stop=0.9)] == [0.0, 0.0]


def test_bad_arguments_are_one_line_errors(two, tmp_path, capsys, monkeypatch):
    cases = [([str(tmp_path / "nowhere")], "nowhere/results.csv: no such file"),
             ([str(two), "--out", str(tmp_path / "a.png")], "the animation is written as .gif or .mp4, not '.png'"),
             ([str(two), "--start", "5"], "--start 5 s is outside the record (0 .. 1 s)"),
             ([str(two), "--start", "0.5", "--stop", "0.2"], "--stop 0.2 s must be after --start 0.5 s")]
    broken = write_results(tmp_path / "broken", TWO, TWO_ROWS)
    (broken / "summary.json").write_text("{")
    cases.append(([str(broken)], "broken/summary.json: not valid JSON"))
    monkeypatch.setattr(anim.shutil, "which", lambda name: None)
    cases.append(([str(two), "--out", str(tmp_path / "a.mp4")], "writing an MP4 needs ffmpeg on PATH"))
    for argv, text in cases:
        assert main(["animate"] + argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("worm-cosim animate: error: ") and text in err and err.count("\n") == 1, err


def test_a_small_gif_has_the_expected_frames(two, capsys):
    from PIL import Image

    assert main(["animate", str(two), "--fps", "10", "--speed", "0.5"]) == 0  # 1 s at 0.05 s a frame
    assert "wrote" in capsys.readouterr().out
    with Image.open(two / "crawl.gif") as im:
        assert im.format == "GIF" and im.n_frames == 21  # frame times 0, 0.05, ..., 1.0
        assert im.info["duration"] == 100 and im.size == (576, 192)



@pytest.mark.parametrize("dpi", [80, 150])
def test_the_clock_and_the_distance_sit_inside_the_frame_with_a_margin(two, dpi):
    """The clock's and the distance's extents, from matplotlib's renderer (no pixels), are at least
    1/4 inch in from the figure's left and right edges and 1/8 inch below its top, apart from each
    other and above the legend; and the text Pillow writes (its font-metric box at the anchor it is
    written at) lies within those extents, so they say where the glyphs are."""
    import dataclasses

    import matplotlib.pyplot as plt
    from PIL import Image, ImageDraw

    crawl = read_crawl(two)
    f = dataclasses.replace(frames(crawl, 10.0)[-1], time=999.99, distance=-0.9999)   # wide strings
    scene = anim._Scene(crawl, f.view[1] - f.view[0], dpi)
    try:
        scene.draw(f)
        assert (scene.clock.get_text(), scene.distance.get_text()) == ("t = 999.99 s", "distance  -99.99 cm")
        fig = scene.fig.bbox
        clock, dist = scene.text_extents()   # matplotlib's renderer, unhinted (as Pillow writes them)
        legend = scene.ax.texts[0].get_window_extent(scene.fig.canvas.get_renderer())
        for e in (clock, dist):
            assert e.width > 0 and e.height > 0
            assert e.x0 >= fig.x0 + dpi / 4 and e.x1 <= fig.x1 - dpi / 4, (e, fig)
            assert e.y1 <= fig.y1 - dpi / 8 and e.y0 >= legend.y1, (e, fig, legend)
        assert clock.x1 < dist.x0
        draw = ImageDraw.Draw(Image.new("RGB", (round(fig.width), round(fig.height))))
        height = scene.height_px
        for e, artist, xy, anchor in zip((clock, dist), (scene.clock, scene.distance), scene.text_anchors,
                                         ("ls", "rs")):
            left, top, right, bottom = draw.textbbox(xy, artist.get_text(), font=scene.font, anchor=anchor)
            assert e.x0 - 1.5 <= left and right <= e.x1 + 1.5, (left, right, e)
            assert height - e.y1 - 1.5 <= top and bottom <= height - e.y0 + 1.5, (top, bottom, e, height)
    finally:
        plt.close(scene.fig)


def test_an_mp4_pipes_each_frame_to_ffmpeg_as_raw_rgba(two, tmp_path, monkeypatch):
    """No ffmpeg on the CI machine: a stand-in on PATH stores what matplotlib's FFMpegWriter pipes to it."""
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text('#!/bin/sh\nfor last in "$@"; do :; done\necho "$@" > "$last.args"\ncat > "$last"\n')
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}:{__import__('os').environ['PATH']}")
    a = anim.animate(two, tmp_path / "crawl.mp4", fps=4, speed=1)
    assert a.frames == 5
    assert (tmp_path / "crawl.mp4").stat().st_size == 5 * 576 * 192 * 4  # five RGBA frames of 576 x 192
    args = (tmp_path / "crawl.mp4.args").read_text()
    assert "-s 576x192" in args and "-pix_fmt rgba" in args and "-framerate 4" in args and "libx264" in args


def test_the_nseg_module_plants_inflate_the_links_and_anchor_the_masses(tmp_path):
    """`worm-cosim scenario nseg` records pneumatics<j>.p_central (link j) and the anchoring chambers
    pneumatics<i>.p_rear (mass i < N) and pneumatics<N-1>.p_front (mass N)."""
    n = 3
    cols = ([f"worm_dynamics.x{i}" for i in range(1, n + 1)] + [f"worm_dynamics.stuck{i}" for i in range(1, n + 1)]
            + ["pneumatics1.p_rear", "pneumatics1.p_central", "pneumatics2.p_rear", "pneumatics2.p_central",
               "pneumatics2.p_front"])
    rows = [[0.0, 0.0, 0.0, 0.0, 1, 1, 1, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.1, 0.0, 0.01, 0.02, 1, 0, 1, 8000.0, 20000.0, 2000.0, 10000.0, 4000.0]]
    crawl = read_crawl(write_results(tmp_path / "n3", cols, rows))
    assert crawl.n == 3 and crawl.link_source == "pneumatics1.p_central, pneumatics2.p_central"
    assert crawl.anchors is not None
    # each signal scaled by the largest of its kind: links by 20000 Pa, anchors by 8000 Pa
    assert crawl.links[:, 1] == pytest.approx([1.0, 0.5])
    assert crawl.anchors[:, 1] == pytest.approx([1.0, 0.25, 0.5])


def test_analysis_animate_true_draws_the_run(tmp_path, fmu_dir):
    from orchestrator import run_scenario

    root = Path(__file__).resolve().parents[1]
    scen = tmp_path / "smoke_animated.toml"
    scen.write_text(f'extends = "{root / "scenarios" / "smoke.toml"}"\n[simulation]\nstop_time = 0.5\n'
                    f'[analysis]\nanimate = true\n')
    r = run_scenario(scen, tmp_path / "out", fmu_dir=fmu_dir, overrides={"simulation.execution": "in-process"})
    assert r.summary["animation"] == {"file": "crawl.gif", "frames": 11}
    from PIL import Image

    assert Image.open(tmp_path / "out" / "crawl.gif").n_frames == 11
