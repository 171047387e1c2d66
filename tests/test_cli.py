"""The command line prints the channel table and rejects bad input with a message."""

from pathlib import Path

import pytest

from impactsim.cli import main


def test_impact_command_prints_the_channel_table(capsys):
    main(["impact", "--v-in", "0.6", "--set", "eps=0.8"])
    out = capsys.readouterr().out
    for label in (
        "solid damping",
        "capillary hysteresis",
        "viscous liquid",
        "air drag",
        "ledger residual",
    ):
        assert label in out


WATER_FIT = str(Path(__file__).parents[1] / "fits" / "paper-like" / "fit.toml")


@pytest.mark.parametrize(
    "argv,message",
    [
        (["impact", "--v-in", "0.6", "--set", "eps=1.5"], "Params.eps"),
        (["impact", "--v-in", "-1"], "v_in"),
        (["impact", "--v-in", "0.6", "--set", "colour=red"], "unknown parameter"),
        (["impact", "--v-in", "0.6", "--set", "eps"], "NAME=VALUE"),
        (["impact", "--v-in", "0.6", "--set", "clamp=maybe"], "not a yes or no"),
        (["impact", "--v-in", "0.6", "--set", "eps=abc"], "not a number"),
        # the posterior's settings and priors are checked before anything compiles
        (["posterior", WATER_FIT, "--chains", "1"], "chains must be"),
        (["posterior", WATER_FIT, "--bounds", "delta=1e-9"], "LOW,HIGH"),
        (
            ["posterior", WATER_FIT, "--bounds", "delta=1e-3,1e-9"],
            "0 < low < high",
        ),
    ],
)
def test_bad_input_exits_with_a_message(argv, message):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert message in str(info.value)


def test_clamp_takes_yes_and_no_words():
    from impactsim._arguments import parse_sets as _parse_sets

    for word, value in [("yes", True), ("ON", True), ("1", True), ("no", False), ("off", False)]:
        assert _parse_sets([f"clamp={word}"]) == {"clamp": value}


def test_drop_command_prints_the_bounces_and_writes_figures(capsys, tmp_path):
    main(["drop", "--height", "0.02", "--bounces", "12", "--plot", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "CAPTURED" in out and "captured at impact" in out and "ledger residual" in out
    assert "2.05460" in out  # E_0 = m g H0 [uJ]
    for name in ("trajectory.png", "return_map.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_track_command_turns_a_record_into_a_return_map(capsys, tmp_path):
    """SYNTHETIC record: the simulated paper drop at 491.3 frames/s with 7 um of noise."""
    import numpy as np

    import impactsim as im

    traj = im.trajectory(im.Params(), 0.02, 12)
    rng = np.random.default_rng(5)
    s = np.asarray(traj.s) + 7e-6 * rng.standard_normal(traj.s.shape)
    record = tmp_path / "record.csv"
    lines = ["# SYNTHETIC: impactsim.trajectory of the paper drop + 7 um noise", "t,s"]
    lines += [f"{t!r},{x!r}" for t, x in zip(np.asarray(traj.t).tolist(), s.tolist())]
    record.write_text("\n".join(lines) + "\n")
    out_csv = tmp_path / "rm.csv"
    main(["track", str(record), "--out", str(out_csv)])
    assert "return-map points" in capsys.readouterr().out
    data = im.ReturnMap.read_csv(out_csv)
    assert "record.csv" in data.comment
    truth = np.asarray(traj.drop.E)
    n = len(data)
    assert n == int(traj.drop.num_impacts) - 1  # release + 3 apexes -> 3 pairs
    z = (np.asarray(data.E_next) - truth[1 : n + 1]) / np.asarray(data.sigma)
    assert np.all(np.abs(z) < 4)


def test_track_command_reports_bad_files(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,s\n0.0,0.02\n0.002,abc\n")
    with pytest.raises(SystemExit) as info:
        main(["track", str(bad)])
    assert "line 3" in str(info.value)


def test_python_dash_m_impactsim_is_the_command_line():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "impactsim", "--help"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert "reproduce" in out.stdout and "sweep" in out.stdout


def test_track_impact_times_writes_the_acoustic_return_map(tmp_path, capsys):
    """`impactsim track --impact-times`: one column per drop (a shorter one ends in empty
    cells), each drop's energies from `from_bounce_times`, their pairs in one return map."""
    import numpy as np

    import impactsim as im
    from impactsim._experiment.acoustic import from_bounce_times

    g = 9.81  # a dry bead: intervals shrinking by eps = 0.9, two drops from different heights
    drops = {
        "high": np.cumsum([0.0] + [2 * np.sqrt(2 * 0.02 / g) * 0.9**n for n in range(6)]),
        "low": 1.0 + np.cumsum([0.0] + [2 * np.sqrt(2 * 0.01 / g) * 0.9**n for n in range(4)]),
    }
    drops = {name: [float(x) for x in t] for name, t in drops.items()}
    rows = ["high,low"] + [
        f"{drops['high'][k]!r},{drops['low'][k]!r}"
        if k < len(drops["low"])
        else f"{drops['high'][k]!r},"
        for k in range(len(drops["high"]))
    ]
    times = tmp_path / "times.csv"
    times.write_text("# impact instants [s]\n" + "\n".join(rows) + "\n")
    out = tmp_path / "map.csv"
    main(["track", "--impact-times", str(times), "--out", str(out), "--set", "drag=morrison"])
    assert "2 drop(s), 8 return-map points" in capsys.readouterr().out  # 5 + 3 pairs
    data = im.ReturnMap.read_csv(out)
    params = im.Params(drag="morrison")
    E = [from_bounce_times(t, params) for t in drops.values()]
    np.testing.assert_array_equal(data.E_n, np.concatenate([e[:-1] for e in E]))
    np.testing.assert_array_equal(data.E_next, np.concatenate([e[1:] for e in E]))
    assert data.sigma is None and "acoustic" in data.comment
