"""The command line prints the channel table and rejects bad input with a message."""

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


def test_reproduce_prints_both_impacts_and_the_paper_forms(capsys):
    main(["reproduce"])
    out = capsys.readouterr().out
    assert "0.6264" in out and "0.2035 uJ" in out and "0.2760 uJ" in out


@pytest.mark.parametrize(
    "argv,message",
    [
        (["impact", "--v-in", "0.6", "--set", "eps=1.5"], "Params.eps"),
        (["impact", "--v-in", "-1"], "v_in"),
        (["impact", "--v-in", "0.6", "--set", "colour=red"], "unknown parameter"),
        (["impact", "--v-in", "0.6", "--set", "eps"], "NAME=VALUE"),
    ],
)
def test_bad_input_exits_with_a_message(argv, message):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert message in str(info.value)
