"""Every input refused clearly: one table of what a user may hand the package and the error
it must raise (type and message), the command line's exits (one line, no traceback), the
readers fuzzed with garbage (only `DataFileError`, naming the file), and the files the
package writes: atomic, and a copy cut short is refused on reading."""

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import impactsim as im
from impactsim import DataFileError, Params
from impactsim._core.files import atomic_write
from impactsim._experiment.acoustic import read_impact_times
from impactsim._experiment.tracking import read_track_csv
from impactsim._inference.fitfile import load_fit_file
from impactsim.cli import main

GOOD_MAP = "E_n,E_next,sigma\n1e-6,8e-7,1e-9\n8e-7,6e-7,1e-9\n6e-7,4.5e-7,1e-9\n"
RECORD_T = np.arange(40) / 500.0  # a short tracked record: frames of a rising flight
RECORD_S = 5e-3 + 0.2 * RECORD_T - 0.5 * 9.81 * RECORD_T**2
# a record of something else: a grain on a spring, not in free flight (10 um of noise)
WOBBLE_T = np.arange(200) / 500.0
WOBBLE_S = (
    6e-3
    + 2e-3 * np.sin(2 * np.pi * 3 * WOBBLE_T)
    + 1e-5 * np.random.default_rng(1).standard_normal(200)
)


def _file(folder, name, text):
    path = folder / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def _map(folder, text):
    return im.ReturnMap.read_csv(_file(folder, "map.csv", text))


def _track(folder, text):
    return read_track_csv(_file(folder, "track.csv", text))


def _times(folder, text):
    return read_impact_times(_file(folder, "times.csv", text))


def _fit_file(folder, text, data=GOOD_MAP):
    _file(folder, "map.csv", data)
    return load_fit_file(_file(folder, "fit.toml", text))


_MAP = im.ReturnMap([1e-6, 8e-7, 6e-7], [8e-7, 6e-7, 4.5e-7])

# (id, call(tmp_path), error type, message pattern): what a user may hand the package
CASES = [
    # parameters: non-physical, non-finite, wrong kind
    ("eps above one", lambda d: Params(eps=1.5), ValueError, r"Params.eps = 1.5 is outside"),
    ("eps NaN", lambda d: Params(eps=float("nan")), ValueError, r"Params.eps = nan"),
    ("negative radius", lambda d: Params(R=-1e-3), ValueError, r"Params.R = -0.001 m"),
    ("infinite radius", lambda d: Params(R=np.inf), ValueError, r"Params.R = inf m"),
    ("text for a radius", lambda d: Params(R="big"), ValueError, r"Params.R must be a number"),
    ("text in a batch", lambda d: Params(eta=[1e-3, "x"]), ValueError, r"Params.eta must be"),
    ("negative bridge", lambda d: Params(Vt=-0.1), ValueError, r"Params.Vt"),
    ("zero viscosity of air", lambda d: Params(eta_air=-1.0), ValueError, r"Params.eta_air"),
    ("unknown geometry", lambda d: Params(geometry="cube"), ValueError, r"geometry must be"),
    ("unknown drag law", lambda d: Params(drag="newton"), ValueError, r"drag must be one of"),
    ("unknown bridge force", lambda d: Params(capillary="kelvin"), ValueError, r"capillary"),
    ("unknown rupture law", lambda d: Params(rupture="pitois"), ValueError, r"rupture must be"),
    ("unknown wall radius", lambda d: Params(wall_radius="3R"), ValueError, r"wall_radius"),
    (
        "a wall radius for two spheres",
        lambda d: Params(geometry="sphere-sphere", wall_radius="R"),
        ValueError,
        r"convention at a wall",
    ),
    (
        "a bridge beyond Willett's fit",  # Vw = 30 / 8: f4 > 0, no finite pull at contact
        lambda d: Params(capillary="willett-full", Vt=30.0),
        ValueError,
        r"outside Willett's fit at Vw = V / Rb\^3 = 3.75",
    ),
    ("unknown DEM preset", lambda d: im.dem_preset("pfc"), ValueError, r"unknown DEM preset"),
    (
        "a drop of a sphere lighter than its liquid",
        lambda d: im.drop(Params(buoyancy=True, rho=900.0, rho_air=1000.0), 0.02, 2),
        ValueError,
        r"denser than its fluid",
    ),
    (
        "a dynamic bridge with Willett's full fit",
        lambda d: Params(bridge="dynamic", capillary="willett-full"),
        ValueError,
        r"dynamic' takes Willett's closed-form force",
    ),
    (
        "a dynamic bridge without surface tension or a time",
        lambda d: Params(bridge="dynamic", gamma=0.0),
        ValueError,
        r"no capillary-wave time.*tau_b > 0",
    ),
    ("a negative bridge time", lambda d: Params(tau_b=-1e-4), ValueError, r"Params.tau_b"),
    ("a liquid without density", lambda d: Params(rho_liq=0.0), ValueError, r"Params.rho_liq"),
    (
        "a drop released within the dynamic bridge's reach",
        lambda d: im.drop(Params(bridge="dynamic", Vt=2.0), 7e-4, 2),
        ValueError,
        r"max\(h_film, h_b\)",
    ),
    (
        "a trajectory of the dynamic bridge",
        lambda d: im.trajectory(Params(bridge="dynamic"), 0.02, 2),
        ValueError,
        r"not sampled yet",
    ),
    (
        "Stokes numbers and restitutions of two lengths",
        lambda d: im.fit_wet_restitution(np.ones(3), np.ones(4)),
        ValueError,
        r"1-D of one length",
    ),
    (
        "a negative Stokes number",
        lambda d: im.fit_wet_restitution([-1.0, 2.0, 3.0], [0.1, 0.2, 0.3]),
        ValueError,
        r"St must be finite and positive",
    ),
    (
        "a NaN restitution",
        lambda d: im.fit_wet_restitution([10.0, 20.0, 30.0], [0.1, np.nan, 0.3]),
        ValueError,
        r"eps_wet must be finite",
    ),
    (
        "two rebounds for two free values",
        lambda d: im.fit_wet_restitution([1.0, 20.0, 30.0], [0.0, 0.2, 0.3]),
        ValueError,
        r"2 rebound\(s\).*more than 2",
    ),
    (
        "a dry restitution above one",
        lambda d: im.fit_wet_restitution([10.0, 20.0, 30.0], [0.1, 0.2, 0.3], e_dry=1.2),
        ValueError,
        r"e_dry must lie in",
    ),
    (
        "a DEM preset for two spheres",
        lambda d: im.dem_preset("yade", Params(geometry="sphere-sphere")),
        ValueError,
        r"only at a wall",
    ),
    ("unknown field", lambda d: Params().replace(colour=1), ValueError, r"no field.*colour"),
    # impacts and drops: impossible requests
    ("negative speed", lambda d: im.impact(Params(), -1.0), ValueError, r"v_in = -1.0 m/s"),
    ("NaN speed", lambda d: im.impact(Params(), np.nan), ValueError, r"v_in = nan"),
    ("speeds as a vector", lambda d: im.impact(Params(), np.ones(3)), ValueError, r"scalar"),
    ("params not Params", lambda d: im.impact({"eps": 0.8}, 0.6), TypeError, r"Params"),
    ("zero bounces", lambda d: im.drop(Params(), 0.02, 0), ValueError, r"bounces"),
    ("NaN height", lambda d: im.drop(Params(), np.nan, 4), ValueError, r"H0 = nan m"),
    (
        "drop from below the rupture distance",
        lambda d: im.drop(Params(), 1e-4, 4),
        ValueError,
        r"below the rupture distance s_c",
    ),
    (
        "drop into the film",
        lambda d: im.drop(Params(h_film=1e-4), 5e-5, 4),
        ValueError,
        r"above the film",
    ),
    (
        "two spheres dropped",
        lambda d: im.drop(Params(geometry="sphere-sphere"), 0.02, 4),
        ValueError,
        r"sphere-plate",
    ),
    ("no gravity", lambda d: im.drop(Params(g=0.0), 0.02, 4), ValueError, r"gravity"),
    ("negative energy", lambda d: im.return_map(Params(), np.array([-1e-7])), ValueError, r"E_n"),
    # return maps in memory
    ("two points", lambda d: im.ReturnMap([1e-6, 8e-7], [8e-7, 6e-7]), ValueError, r"3 points"),
    (
        "unequal lengths",
        lambda d: im.ReturnMap([1e-6, 8e-7, 6e-7], [8e-7, 6e-7]),
        ValueError,
        r"same length",
    ),
    (
        "zero sigma",
        lambda d: im.ReturnMap([1, 2, 3], [1, 2, 3], [0, 1, 1]),
        ValueError,
        r"sigma\[0\]",
    ),
    # fits: more free parameters than data, names that are not parameters
    (
        "more free parameters than data points",
        lambda d: im.fit_return_map(_MAP, Params(), ["eps", "Vt", "delta", "theta"]),
        ValueError,
        r"3 data points and 0 priors cannot determine 4",
    ),
    (
        "unknown free name",
        lambda d: im.fit_return_map(_MAP, Params(), ["bogus"]),
        ValueError,
        r"unknown parameter 'bogus'",
    ),
    (
        "a free name twice",
        lambda d: im.fit_return_map(_MAP, Params(), ["eps", "eps"]),
        ValueError,
        r"twice",
    ),
    ("nothing free", lambda d: im.fit_return_map(_MAP, Params(), []), ValueError, r"empty"),
    (
        "a start for a fixed parameter",
        lambda d: im.fit_return_map(_MAP, Params(), ["eps"], start={"Vt": 0.1}),
        ValueError,
        r"start names 'Vt', which is not free",
    ),
    (
        "a start for a fixed parameter of a trajectory fit",
        lambda d: im.fit_trajectory(RECORD_T, RECORD_S, Params(), ["eps"], start={"Vt": 0.1}),
        ValueError,
        r"start names 'Vt', which is not free \(free: eps, H0, t0\)",
    ),
    (
        "a start for the release of a trajectory fit that holds it",
        lambda d: im.fit_trajectory(
            RECORD_T, RECORD_S, Params(), ["eps"], fit_release=False, start={"H0": 0.01}
        ),
        ValueError,
        r"start names 'H0', which is not free",
    ),
    # tracked records in memory
    (
        "times decreasing",
        lambda d: im.fit_flights(RECORD_T[::-1], RECORD_S, Params()),
        ValueError,
        r"strictly increasing",
    ),
    (
        "a frame twice",
        lambda d: im.fit_flights(np.r_[0.0, RECORD_T[:-1]], RECORD_S, Params()),
        ValueError,
        r"strictly increasing",
    ),
    (
        "NaN position",
        lambda d: im.fit_flights(RECORD_T, np.r_[np.nan, RECORD_S[1:]], Params()),
        ValueError,
        r"s\[0\] = nan",
    ),
    (
        "t and s of two lengths",
        lambda d: im.fit_flights(RECORD_T, RECORD_S[1:], Params()),
        ValueError,
        r"same length",
    ),
    (
        "a record at the plate",
        lambda d: im.fit_flights(RECORD_T, 0 * RECORD_S, Params()),
        ValueError,
        r"no flight",
    ),
    (
        "a record of something else",
        lambda d: im.fit_flights(WOBBLE_T, WOBBLE_S, Params()),
        ValueError,
        r"do not fit one free flight: rms .* against a tracking noise of (9\.\d+e-06|1\.\d+e-05) m",
    ),
    ("one impact time", lambda d: im.from_bounce_times([0.1], Params()), ValueError, r"at least 2"),
    # return-map CSV files
    ("empty CSV", lambda d: _map(d, ""), DataFileError, r"map.csv, line 1: no header"),
    (
        "CSV missing a column",
        lambda d: _map(d, "E_n\n1\n2\n3\n"),
        DataFileError,
        r"line 1: missing column 'E_next'",
    ),
    (
        "CSV unknown column",
        lambda d: _map(d, "E_n,E_next,T\n1,1,1\n"),
        DataFileError,
        r"unexpected column",
    ),
    (
        "CSV text in a number",
        lambda d: _map(d, GOOD_MAP.replace("8e-7,6e-7", "8e-7,six")),
        DataFileError,
        r"line 3: E_next value 'six' is not a number",
    ),
    (
        "CSV negative energy",
        lambda d: _map(d, GOOD_MAP.replace("8e-7,6e-7", "-8e-7,6e-7")),
        DataFileError,
        r"line 3: E_n = '-8e-7' J is negative",
    ),
    (
        "CSV infinite energy",
        lambda d: _map(d, GOOD_MAP.replace("1e-6", "inf")),
        DataFileError,
        r"line 2: E_n = 'inf' is not finite",
    ),
    (
        "CSV short row",
        lambda d: _map(d, GOOD_MAP + "1e-7,5e-8\n"),
        DataFileError,
        r"line 5: 2 field\(s\), expected 3",
    ),
    ("CSV two points", lambda d: _map(d, "E_n,E_next\n1,1\n2,2\n"), DataFileError, r"at least 3"),
    (
        "CSV sigma on some rows",
        lambda d: _map(d, GOOD_MAP.replace(",1e-9\n8", ",\n8")),
        DataFileError,
        r"sigma is",
    ),
    (
        "CSV binary",
        lambda d: _map(d, b"\x89PNG\r\n\x1a\n\xff\xfe"),
        DataFileError,
        r"not UTF-8 text",
    ),
    ("CSV with NUL", lambda d: _map(d, GOOD_MAP + "\0\0\0"), DataFileError, r"NUL"),
    (
        "CSV missing",
        lambda d: im.ReturnMap.read_csv(d / "nowhere.csv"),
        DataFileError,
        r"nowhere.csv: cannot be read",
    ),
    (
        "CSV cut short",
        lambda d: _map(d, "# impactsim return map: 4 points\n" + GOOD_MAP),
        DataFileError,
        r"ends after 3 point\(s\), but its first line says 4: it was cut short",
    ),
    # tracked-record CSV files
    (
        "record without header",
        lambda d: _track(d, "0,1\n1,2\n"),
        DataFileError,
        r"line 1: the header must be t,s",
    ),
    ("record empty", lambda d: _track(d, "# nothing\n"), DataFileError, r"no header line"),
    (
        "record text in a number",
        lambda d: _track(d, "t,s\n0,1e-3\n0.002,high\n"),
        DataFileError,
        r"line 3: non-numeric",
    ),
    (
        "record NaN",
        lambda d: _track(d, "t,s\n0,1e-3\n0.002,nan\n"),
        DataFileError,
        r"line 3: a value that is not finite",
    ),
    (
        "record times not increasing",
        lambda d: _track(d, "t,s\n0,1\n0.002,1\n0.001,1\n"),
        DataFileError,
        r"line 4: t = 0.001 s is not after t = 0.002 s on line 3",
    ),
    (
        "record duplicate time",
        lambda d: _track(d, "t,s\n0,1\n# lost\n0,1\n"),
        DataFileError,
        r"line 4: t = 0.0 s is not after",
    ),
    (
        "record three columns",
        lambda d: _track(d, "t,s\n0,1,2\n"),
        DataFileError,
        r"line 2: expected 2 fields",
    ),
    ("record binary", lambda d: _track(d, b"t,s\n\xff\xff"), DataFileError, r"not UTF-8"),
    # impact times (the acoustic method)
    ("times empty", lambda d: _times(d, "# none\n"), DataFileError, r"times.csv: no header"),
    (
        "times no names",
        lambda d: _times(d, "0.1,0.2\n"),
        DataFileError,
        r"line 1: the header must name each drop \(e.g. t\), got numbers",
    ),
    (
        "times twice named",
        lambda d: _times(d, "a,a\n0,0\n1,1\n"),
        DataFileError,
        r"line 1: the header must name each drop once",
    ),
    (
        "times text",
        lambda d: _times(d, "t\n0.1\nsoon\n"),
        DataFileError,
        r"line 3: 'soon' in drop 't' is not a number",
    ),
    (
        "times inf",
        lambda d: _times(d, "t\n0.1\ninf\n"),
        DataFileError,
        r"line 3: 'inf' in drop 't' is not finite",
    ),
    (
        "times repeated",
        lambda d: _times(d, "t\n0.1\n0.1\n"),
        DataFileError,
        r"line 3: drop 't': 0.1 s is not after 0.1 s",
    ),
    (
        "times gap",
        lambda d: _times(d, "a,b\n0,0\n1,\n2,3\n"),
        DataFileError,
        r"line 4: drop 'b' goes on after an empty cell",
    ),
    (
        "times one impact",
        lambda d: _times(d, "a,b\n0,0\n1,\n"),
        DataFileError,
        r"line 2: drop 'b' has 1 impact\(s\), needs 2",
    ),
    (
        "times ragged",
        lambda d: _times(d, "a,b\n0\n"),
        DataFileError,
        r"line 2: expected 2 fields, got 1",
    ),
    # fit definitions (TOML)
    ("TOML empty", lambda d: _fit_file(d, ""), DataFileError, r"'free' is missing"),
    ("TOML invalid", lambda d: _fit_file(d, "free = [eps"), DataFileError, r"not valid TOML"),
    (
        "TOML unknown key",
        lambda d: _fit_file(d, 'fre = ["eps"]\ndata = "map.csv"'),
        DataFileError,
        r"unknown key\(s\) \['fre'\]",
    ),
    (
        "TOML data and sets",
        lambda d: _fit_file(d, 'free = ["eps"]'),
        DataFileError,
        r"either 'data'",
    ),
    (
        "TOML unknown parameter",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "map.csv"\n[params]\ncolour = 1'),
        DataFileError,
        r"\[params\]: unknown parameter\(s\) \['colour'\]",
    ),
    (
        "TOML text for a number",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "map.csv"\n[params]\neps = "high"'),
        DataFileError,
        r"\[params\].eps must be a number",
    ),
    (
        "TOML non-physical value",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "map.csv"\n[params]\neps = 2.0'),
        DataFileError,
        r"fit.toml: \[params\]: Params.eps = 2.0",
    ),
    (
        "TOML prior of text",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "map.csv"\n[priors]\neps = ["a", 1]'),
        DataFileError,
        r"priors.eps must be \[mean, sd\]",
    ),
    (
        "TOML start a bool",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "map.csv"\n[start]\neps = true'),
        DataFileError,
        r"start.eps must be a number",
    ),
    (
        "TOML params not a table",
        lambda d: _fit_file(d, 'free = "eps"\ndata = "map.csv"\nparams = 3'),
        DataFileError,
        r"params must be a table",
    ),
    (
        "TOML missing data file",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "gone.csv"'),
        DataFileError,
        r"gone.csv: cannot be read",
    ),
    (
        "TOML bad data file",
        lambda d: _fit_file(d, 'free = ["eps"]\ndata = "map.csv"', data="E_n\n"),
        DataFileError,
        r"map.csv, line 1: missing column",
    ),
]


@pytest.mark.parametrize("call,error,message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_refused_with_a_clear_error(tmp_path, call, error, message):
    with pytest.raises(error, match=message):
        call(tmp_path)


# --- the command line ---------------------------------------------------------------------

CLI_CASES = [
    (["impact", "--v-in", "0.6", "--set", "colour=red"], r"unknown parameter 'colour'"),
    (["impact", "--v-in", "0.6", "--set", "clamp=maybe"], r"clamp: 'maybe' is not a yes or no"),
    (["impact", "--v-in", "0.6", "--set", "eps=abc"], r"eps: 'abc' is not a number"),
    (["impact", "--v-in", "0.6", "--set", "eps=1.5"], r"Params.eps = 1.5 is outside"),
    (["impact", "--v-in", "-1"], r"v_in = -1.0 m/s"),
    (["drop", "--height", "1e-4"], r"below the rupture distance"),
    (["drop", "--bounces", "0"], r"bounces must be a positive int"),
    (["track", "{d}/nowhere.csv"], r"nowhere.csv: cannot be read"),
    (["track", "{d}/bad_track.csv"], r"bad_track.csv, line 3: non-numeric"),
    (["track"], r"give a tracked record \(a t,s CSV\) or --impact-times FILE"),
    (["track", "--impact-times", "{d}/bad_times.csv"], r"bad_times.csv, line 3: 'x' in drop 't'"),
    (["fit", "{d}/bad_map.csv"], r"bad_map.csv, line 1: missing column 'E_next'"),
    (["fit", "{d}/fit.toml"], r"fit.toml: not valid TOML"),
    (["fit", "{d}/good.csv", "--free", "eps,Vt,delta,theta"], r"cannot determine 4 free"),
    (["fit", "{d}/good.csv", "--prior", "eps=0.8"], r"--prior eps expects MEAN,SD"),
    (["sweep", "--grid", "colour=1,2"], r"cannot sweep 'colour'"),
    (["sweep", "--grid", "eps=0.5:0.9"], r"--grid expects NAME=START:STOP:N"),
    (["sensitivity", "--v-in", "0.6", "--wrt", "bogus"], r"unknown parameter\(s\) \['bogus'\]"),
]


@pytest.fixture
def cli_files(tmp_path):
    _file(tmp_path, "bad_track.csv", "t,s\n0,1e-3\n0.002,lost\n")
    _file(tmp_path, "bad_map.csv", "E_n\n1\n")
    _file(tmp_path, "bad_times.csv", "t\n0.1\nx\n")
    _file(tmp_path, "good.csv", GOOD_MAP)
    _file(tmp_path, "fit.toml", "free = [")
    return tmp_path


@pytest.mark.parametrize("argv,message", CLI_CASES, ids=[" ".join(a[:3]) for a, _ in CLI_CASES])
def test_the_command_line_exits_with_one_line(cli_files, argv, message):
    argv = [a.format(d=cli_files) for a in argv]
    with pytest.raises(SystemExit) as info:
        main(argv)
    text = str(info.value.code)
    assert info.value.code not in (0, None)  # a string code: Python prints it, exits with 1
    assert "\n" not in text and "Traceback" not in text
    assert __import__("re").search(message, text), text


@pytest.mark.parametrize(
    "argv", [["fit", "{d}/bad_map.csv"], ["track", "{d}/bad_track.csv", "--out", "{d}/x.csv"]]
)
def test_the_installed_command_prints_no_traceback(cli_files, argv):
    argv = [a.format(d=cli_files) for a in argv]
    done = subprocess.run(
        [sys.executable, "-m", "impactsim.cli", *argv], capture_output=True, text=True
    )
    assert done.returncode == 1
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert done.stderr.startswith("error: ")


def test_a_failed_sweep_closes_the_dask_client_and_cluster(monkeypatch):
    distributed = pytest.importorskip("distributed")
    opened = []

    class Recording(distributed.Client):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            opened.append(self)

    monkeypatch.setattr(distributed, "Client", Recording)
    with pytest.raises(SystemExit, match="cannot sweep 'colour'"):
        main(["sweep", "--grid", "colour=1,2", "--dask", "local:1", "--no-plot"])
    (client,) = opened
    assert client.status == "closed"
    assert client.cluster.status.name == "closed"  # the LocalCluster it started, too


# --- the readers, fuzzed ------------------------------------------------------------------

_CSV_ALPHABET = st.sampled_from(list("E_nxtsigma,.-+e0123456789 #\n\r\t\"'infa") + ["\u00e9"])
_GARBAGE = st.one_of(
    st.binary(max_size=300),
    st.text(_CSV_ALPHABET, max_size=300).map(str.encode),
    st.text(_CSV_ALPHABET, max_size=200).map(lambda s: (GOOD_MAP + s).encode()),
    st.text(_CSV_ALPHABET, max_size=200).map(lambda s: ("t,s\n0,1\n" + s).encode()),
    st.text(max_size=200).map(lambda s: f'free = ["eps"]\ndata = "map.csv"\n{s}'.encode()),
)
_READERS = {
    "return map": im.ReturnMap.read_csv,
    "tracked record": read_track_csv,
    "impact times": read_impact_times,
    "fit file": load_fit_file,
}


@settings(max_examples=600, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=_GARBAGE)
def test_readers_raise_only_their_own_error_on_garbage(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("fuzz")
    _file(folder, "map.csv", GOOD_MAP)  # what a fit file may name
    path = _file(folder, "input", data)
    for name, reader in _READERS.items():
        try:
            reader(path)
        except DataFileError as error:
            assert str(error).startswith(str(folder)), (name, str(error))
        # anything else propagates and fails the test: an unrelated exception


# --- files written: atomic, and checked on reading -------------------------------------------


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_a_written_return_map_cut_short_anywhere_is_refused(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("cut")
    n = data.draw(st.integers(3, 8))
    E = np.geomspace(2e-6, 1e-7, n + 1)
    sigma = data.draw(st.sampled_from([None, np.full(n, 1e-9)]))
    im.ReturnMap(E[:-1], E[1:], sigma, comment="SYNTHETIC").write_csv(folder / "m.csv")
    whole = (folder / "m.csv").read_bytes()
    cut = data.draw(st.integers(0, len(whole) - 1))
    (folder / "cut.csv").write_bytes(whole[:cut])
    with pytest.raises(DataFileError):
        im.ReturnMap.read_csv(folder / "cut.csv")


def test_an_interrupted_write_leaves_the_earlier_file(tmp_path):
    path = tmp_path / "map.csv"
    _MAP.write_csv(path)
    before = path.read_bytes()

    class Interrupted(Exception):
        pass

    with pytest.raises(Interrupted):
        with atomic_write(path) as handle:
            handle.write("E_n,E_next\n1e-6,")
            raise Interrupted
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["map.csv"]  # no temporary file left behind
    mode = os.stat(path).st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # not mkstemp's 0600


def test_an_interrupted_figure_leaves_the_earlier_one(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from impactsim import plots

    path = tmp_path / "fit.png"
    fig = Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    plots._finish(fig, path)
    before = path.read_bytes()
    assert before.startswith(b"\x89PNG")

    def broken(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(KeyboardInterrupt):
        plots._finish(fig, path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["fit.png"]
