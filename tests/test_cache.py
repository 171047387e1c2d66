"""The persistent compilation cache: on by default, movable, off on request, and a second
process loads the impact instead of compiling it."""

import os
import sys
import textwrap

import pytest

from impactsim._compile import cache

from helpers import fresh_env, last_json, run_python

SCRIPT = textwrap.dedent(
    """
    import json, time
    import jax
    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **kw: hits.append(event) if event.endswith("cache_hits") else None
    )
    start = time.perf_counter()
    import impactsim as im
    from impactsim._compile import cache
    result = im.impact(im.Params(), 0.6)
    print(json.dumps(dict(v_out=float(result.v_out), hits=len(hits), info=cache.info(),
                          seconds=time.perf_counter() - start)))
    """
)


def _run(env_changes: dict, script: str = SCRIPT) -> dict:
    return last_json(run_python(["-c", script], fresh_env(**env_changes)))


def test_a_second_process_loads_the_impact_from_the_cache(tmp_path):
    env = {"IMPACTSIM_CACHE_DIR": str(tmp_path)}
    first = _run(env)
    assert first["hits"] == 0 and first["info"]["entries"] >= 1
    assert first["info"]["path"] == str(tmp_path)
    assert first["info"]["configured_by"] == "impactsim"
    second = _run(env)
    assert second["hits"] >= 1
    assert second["info"]["entries"] == first["info"]["entries"]  # nothing new compiled
    assert second["v_out"] == first["v_out"]  # the same program, the same answer, bitwise
    assert (tmp_path / "exported").is_dir()  # the traced program is kept as well


def test_off_and_the_users_own_configuration(tmp_path):
    script = "import json, jax, impactsim; print(json.dumps(jax.config.jax_compilation_cache_dir))"
    assert _run({"IMPACTSIM_CACHE_DIR": "off"}, script) is None
    own = str(tmp_path / "mine")
    assert _run({"JAX_COMPILATION_CACHE_DIR": own}, script) == own
    assert _run({"XDG_CACHE_HOME": str(tmp_path)}, script) == str(tmp_path / "impactsim" / "jax")


def test_cache_command_shows_and_clears(tmp_path):
    (tmp_path / "jit_something-cache").write_bytes(b"x" * 1000)
    env = {"IMPACTSIM_CACHE_DIR": str(tmp_path)}
    script = (
        "from impactsim.cli import main; main(['cache', 'info']); main(['cache', 'clear']); "
        "main(['cache', 'info']); print('null')"
    )
    stdout = run_python(["-c", script], {**os.environ, **env}, timeout=120)
    assert "1 programs" in stdout and "0 programs" in stdout
    assert "removed 1" in stdout
    assert not any(tmp_path.iterdir())


def test_default_folder_follows_xdg(monkeypatch, tmp_path):
    if sys.platform in ("darwin", "win32"):
        pytest.skip("XDG_CACHE_HOME is the Linux convention")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache.default_dir() == tmp_path / "impactsim" / "jax"
