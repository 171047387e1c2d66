"""ReturnMap: construction and validation, apex-energy pairing, the line fit, the CSV file."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from impactsim._experiment.returnmap import ReturnMap

E_N = [4e-6, 3e-6, 2e-6, 1e-6]
E_NEXT = [3e-6, 2e-6, 1e-6, 0.5e-6]


def _bits(x):
    return np.asarray(x, dtype=np.float64).view(np.uint64)


def _random_map(seed, with_sigma, n=25, comment=""):
    rng = np.random.default_rng(seed)
    E_n = rng.random(n) * 10.0 ** rng.uniform(-9, -3, n)
    E_next = rng.random(n) * 10.0 ** rng.uniform(-9, -3, n)
    sigma = rng.random(n) * 1e-7 + 1e-12 if with_sigma else None
    return ReturnMap(E_n, E_next, sigma, comment=comment)


# --- construction ----------------------------------------------------------------------------


def test_lists_become_float64_jax_arrays():
    rm = ReturnMap(E_N, E_NEXT)
    assert isinstance(rm.E_n, jax.Array) and rm.E_n.dtype == jnp.float64
    assert isinstance(rm.E_next, jax.Array) and rm.E_next.dtype == jnp.float64
    assert rm.sigma is None and rm.comment == ""
    assert len(rm) == 4
    assert "n=4" in repr(rm)
    rm = ReturnMap(np.array(E_N), jnp.array(E_NEXT), [1e-9] * 4, comment="x")
    assert rm.sigma.dtype == jnp.float64


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(E_n=E_N, E_next=E_NEXT[:3]), r"E_next has 3 points but ReturnMap\.E_n has 4"),
        (dict(E_n=E_N, E_next=E_NEXT, sigma=[1e-9] * 5), r"sigma has 5 points"),
        (dict(E_n=E_N[:2], E_next=E_NEXT[:2]), r"at least 3 points, got 2"),
        (dict(E_n=[[1.0, 2.0, 3.0]], E_next=[[1.0, 2.0, 3.0]]), r"E_n must be 1-D"),
        (dict(E_n=[1e-6, 2e-6, -1e-6], E_next=E_NEXT[:3]), r"E_n\[2\] = -1e-06 J is negative"),
        (dict(E_n=E_N[:3], E_next=[1e-6, -0.0, -3.0]), r"E_next\[2\] = -3\.0 J is negative"),
        (dict(E_n=[1e-6, np.nan, 1e-6], E_next=E_NEXT[:3]), r"E_n\[1\] = nan is not finite"),
        (dict(E_n=E_N[:3], E_next=[np.inf, 1.0, 1.0]), r"E_next\[0\] = inf is not finite"),
        (dict(E_n=E_N, E_next=E_NEXT, sigma=[1e-9, 1e-9, 0.0, 1e-9]), r"sigma\[2\] = 0\.0"),
        (dict(E_n=E_N, E_next=E_NEXT, sigma=[1e-9, -1e-9, 1e-9, 1e-9]), r"sigma\[1\]"),
        (dict(E_n=E_N, E_next=E_NEXT, sigma=[1e-9, 1e-9, 1e-9, np.nan]), r"sigma\[3\] = nan"),
    ],
)
def test_construction_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReturnMap(**kwargs)


def test_traced_values_skip_the_check_and_pass_through_jit():
    rm = ReturnMap(E_N, E_NEXT, [1e-9] * 4, comment="c")
    out = jax.jit(lambda m: ReturnMap(m.E_n, m.E_next - m.E_n, m.sigma, m.comment))(rm)
    np.testing.assert_array_equal(out.E_next, np.array(E_NEXT) - np.array(E_N))
    assert out.comment == "c"
    # the comment is static metadata, the arrays are the leaves
    assert len(jax.tree.leaves(rm)) == 3


# --- from_apex_energies ----------------------------------------------------------------------


def test_from_apex_energies_pairs_consecutive_apexes():
    E = [5.0, 4.0, 3.0, 2.0, 1.0]
    rm = ReturnMap.from_apex_energies(E, comment="drop")
    np.testing.assert_array_equal(rm.E_n, [5.0, 4.0, 3.0, 2.0])
    np.testing.assert_array_equal(rm.E_next, [4.0, 3.0, 2.0, 1.0])
    assert rm.sigma is None and rm.comment == "drop"


def test_from_apex_energies_sigma_is_that_of_e_next():
    E = [5.0, 4.0, 3.0, 2.0, 1.0]
    sigma = [np.nan, 0.1, 0.2, 0.3, 0.4]  # sigma[0] is never used
    rm = ReturnMap.from_apex_energies(E, sigma)
    np.testing.assert_array_equal(rm.sigma, [0.1, 0.2, 0.3, 0.4])


def test_from_apex_energies_capture_truncates():
    E = np.array([5.0, 4.0, 3.0, 2.0, 0.0, 1.0, 0.0])
    sigma = np.array([1.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    rm = ReturnMap.from_apex_energies(E, sigma)
    np.testing.assert_array_equal(rm.E_n, [5.0, 4.0, 3.0])
    np.testing.assert_array_equal(rm.E_next, [4.0, 3.0, 2.0])
    np.testing.assert_array_equal(rm.sigma, [0.1, 0.2, 0.3])


def test_from_apex_energies_errors():
    with pytest.raises(ValueError, match=r"at least 4 apex energies .* got 3 \(capture at E\[3\]"):
        ReturnMap.from_apex_energies([5.0, 4.0, 3.0, 0.0, 2.0, 1.0])
    with pytest.raises(ValueError, match=r"got 3$"):
        ReturnMap.from_apex_energies([5.0, 4.0, 3.0])
    with pytest.raises(ValueError, match=r"sigma has shape \(4,\) but E has shape \(5,\)"):
        ReturnMap.from_apex_energies([5.0, 4.0, 3.0, 2.0, 1.0], [1.0] * 4)
    with pytest.raises(ValueError, match=r"E must be 1-D"):
        ReturnMap.from_apex_energies([[5.0, 4.0, 3.0, 2.0]])
    with pytest.raises(ValueError, match=r"E_n\[2\] = -3\.0 J is negative"):
        ReturnMap.from_apex_energies([5.0, 4.0, -3.0, 2.0])


# --- slope_intercept -------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("with_sigma", [False, True])
def test_slope_intercept_matches_polyfit(seed, with_sigma):
    rng = np.random.default_rng(seed)
    x = rng.uniform(1e-7, 5e-6, 40)
    y = 0.67 * x - 2e-7 + rng.normal(0.0, 5e-8, 40) + 3e-7
    sigma = rng.uniform(1e-9, 1e-7, 40) if with_sigma else None
    a, b = ReturnMap(x, y, sigma).slope_intercept()
    assert isinstance(a, float) and isinstance(b, float)
    a_ref, b_ref = np.polyfit(x, y, 1, w=None if sigma is None else 1.0 / sigma)
    np.testing.assert_allclose(a, a_ref, rtol=1e-9)
    np.testing.assert_allclose(b, b_ref, rtol=1e-9, atol=1e-9 * np.max(y))


def test_slope_intercept_recovers_an_exact_line():
    x = np.linspace(1e-6, 4e-6, 7)
    a, b = ReturnMap(x, 0.6724 * x + 1e-7, np.full(7, 1e-9)).slope_intercept()
    np.testing.assert_allclose([a, b], [0.6724, 1e-7], rtol=1e-12)


def test_slope_intercept_all_e_n_equal_is_an_error():
    with pytest.raises(ValueError, match="all E_n are equal"):
        ReturnMap([1.0, 1.0, 1.0], [0.5, 0.6, 0.7]).slope_intercept()


# --- CSV round trip --------------------------------------------------------------------------


@pytest.mark.parametrize("with_sigma", [False, True])
@pytest.mark.parametrize(
    "comment",
    ["", "one line", "SYNTHETIC: made by impactsim.drop\n\n  indented, trailing  \n# hashed"],
)
def test_csv_round_trip_is_bit_exact(tmp_path, with_sigma, comment):
    rm = _random_map(1, with_sigma, comment=comment)
    path = tmp_path / "map.csv"
    rm.write_csv(path)
    back = ReturnMap.read_csv(path)
    np.testing.assert_array_equal(_bits(back.E_n), _bits(rm.E_n))
    np.testing.assert_array_equal(_bits(back.E_next), _bits(rm.E_next))
    if with_sigma:
        np.testing.assert_array_equal(_bits(back.sigma), _bits(rm.sigma))
    else:
        assert back.sigma is None
    assert back.comment == comment
    # and writing it again gives the same file
    again = tmp_path / "again.csv"
    back.write_csv(again)
    assert again.read_bytes() == path.read_bytes()


def test_csv_round_trip_of_extreme_floats(tmp_path):
    values = [0.0, 5e-324, 2.2250738585072014e-308, 0.1, 1 / 3, 1.7976931348623157e308]
    rm = ReturnMap(values, values[::-1], [v or 1e-300 for v in values])
    rm.write_csv(tmp_path / "x.csv")
    back = ReturnMap.read_csv(tmp_path / "x.csv")
    for name in ("E_n", "E_next", "sigma"):
        np.testing.assert_array_equal(_bits(getattr(back, name)), _bits(getattr(rm, name)))


def test_written_format(tmp_path):
    ReturnMap([1.0, 2.0, 3.0], [0.5, 1.5, 2.5], comment="a\n\nb").write_csv(tmp_path / "m.csv")
    assert (tmp_path / "m.csv").read_text() == (
        "# impactsim return map: 3 points\n"
        "# a\n#\n# b\nE_n,E_next,sigma\n1.0,0.5,\n2.0,1.5,\n3.0,2.5,\n"
    )


def _write(tmp_path, text, name="m.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_any_column_order_blank_lines_whitespace_and_crlf(tmp_path):
    text = "#  two spaces\n\nsigma , E_next,E_n\r\n0.1, 2.0 ,3.0\r\n\n0.2,1.0,2.0\n0.3,0.5,1.0\n\n"
    rm = ReturnMap.read_csv(_write(tmp_path, text))
    np.testing.assert_array_equal(rm.E_n, [3.0, 2.0, 1.0])
    np.testing.assert_array_equal(rm.E_next, [2.0, 1.0, 0.5])
    np.testing.assert_array_equal(rm.sigma, [0.1, 0.2, 0.3])
    assert rm.comment == " two spaces"


def test_read_without_sigma_column_or_with_all_empty_sigma(tmp_path):
    rm = ReturnMap.read_csv(_write(tmp_path, "E_next,E_n\n2,3\n1,2\n0.5,1\n"))
    assert rm.sigma is None and rm.comment == ""
    np.testing.assert_array_equal(rm.E_n, [3.0, 2.0, 1.0])
    rm = ReturnMap.read_csv(_write(tmp_path, "E_n,E_next,sigma\n3,2,\n2,1, \n1,0.5,\n"))
    assert rm.sigma is None


HEADER = "# provenance\nE_n,E_next,sigma\n"  # the header is line 2, data start on line 3


@pytest.mark.parametrize(
    "text,match",
    [
        ("", r"line 1: no header line"),
        ("# only a comment\n\n", r"line 2: no header line"),
        (
            "# c\nE_n,sigma\n1,1\n",
            r"line 2: missing column 'E_next' \(found columns: 'E_n', 'sigma'\)",
        ),
        ("E_next\n1\n", r"line 1: missing column 'E_n' \(found columns: 'E_next'\)"),
        ("\nE_n,E_next,foo,bar\n", r"line 2: unexpected column\(s\) 'foo', 'bar'"),
        ("E_n,E_next,E_n\n", r"line 1: column 'E_n' appears twice"),
        (HEADER + "1,1,1\n1,1\n", r"line 4: 2 field\(s\), expected 3 \(E_n,E_next,sigma\)"),
        (HEADER + "1,1,1\n\n1,1,1,1\n", r"line 5: 4 field\(s\), expected 3"),
        (HEADER + "1,1,1\n1,abc,1\n", r"line 4: E_next value 'abc' is not a number"),
        (HEADER + "1e-3x,1,1\n", r"line 3: E_n value '1e-3x' is not a number"),
        (HEADER + "1,1,one\n", r"line 3: sigma value 'one' is not a number"),
        (HEADER + ",1,1\n", r"line 3: empty E_n value"),
        (HEADER + "1,1,1\n1,1,1\n-1e-6,1,1\n", r"line 5: E_n = '-1e-6' J is negative"),
        (HEADER + "1,-2,1\n", r"line 3: E_next = '-2' J is negative"),
        (HEADER + "1,1,1\nnan,1,1\n", r"line 4: E_n = 'nan' is not finite"),
        (HEADER + "1,inf,1\n", r"line 3: E_next = 'inf' is not finite"),
        (HEADER + "1,1,1\n1,1,0\n", r"line 4: sigma = '0' J is not a finite positive number"),
        (HEADER + "1,1,-1e-9\n", r"line 3: sigma = '-1e-9' J is not a finite positive"),
        (HEADER + "1,1,nan\n", r"line 3: sigma = 'nan' J is not a finite positive"),
        (HEADER + "1,1,1\n1,1,\n1,1,1\n", r"line 4: sigma is empty here but given on line 3"),
        (HEADER + "1,1,\n\n1,1,2\n1,1,\n", r"line 5: sigma is given here but empty on line 3"),
        (HEADER + "1,1,1\n1,1,1\n", r"line 4: 2 data row\(s\) after the header on line 2"),
        (HEADER, r"line 2: 0 data row\(s\)"),
        (HEADER + "1,1,1\n# late\n", r"line 4: comment line after the header"),
    ],
)
def test_read_errors_name_file_and_line(tmp_path, text, match):
    path = _write(tmp_path, text, name="bad_map.csv")
    with pytest.raises(ValueError, match=match) as info:
        ReturnMap.read_csv(path)
    assert "bad_map.csv, line " in str(info.value)
