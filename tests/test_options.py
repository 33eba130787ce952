"""The one table of named options (fglocal.core.options): every record that takes an option
stores the member, accepts its name, refuses anything else in one line naming the field, and the
CLI offers exactly the table's names."""

import argparse
import json

import pytest

import fglocal
from fglocal.cli.main import build_parser
from fglocal.core import compiled
from fglocal.core.options import CompileMode, Initializer, Option, PolishEngine, ProposeMove, Refiner, RegionMethod, RobustLoss, SdpSolver, TrackerEngine
from fglocal.errors import InputError
from fglocal.initialization.sdp import SdpSettings
from fglocal.pipeline.regions import RegionSettings
from fglocal.pipeline.search import SearchSettings

TABLE = [Initializer, Refiner, PolishEngine, RobustLoss, RegionMethod, SdpSolver, TrackerEngine, CompileMode, ProposeMove]


@pytest.mark.parametrize("option", TABLE)
def test_a_member_is_its_name_everywhere(option):
    for member in option:
        assert member == member.value and str(member) == member.value and f"{member}" == member.value
        assert json.dumps(member) == json.dumps(member.value)
        assert option.parse(member.value, "x") is member and option.parse(member, "x") is member


@pytest.mark.parametrize("build, field", [
    (lambda v: fglocal.SolveParams(init=v), "init"),
    (lambda v: fglocal.SolveParams(refiner=v), "refiner"),
    (lambda v: fglocal.SolveParams(robust=v), "robust"),
    (lambda v: fglocal.SolveParams(search=SearchSettings(polish_engine=v)), "search.polish_engine"),
    (lambda v: RegionSettings(method=v), "region method"),
    (lambda v: SdpSettings(solver=v), "SDP solver"),
    (lambda v: fglocal.RangeTracker(engine=v), "engine"),
    (lambda v: compiled.set_mode(v), "compiled mode"),
    (lambda v: fglocal.ProposeParams(6, 5.0, 15.0, move=v), "move"),
])
@pytest.mark.parametrize("bad", ["nope", 3, None])
def test_a_bad_option_is_refused_in_one_line_naming_the_field(build, field, bad):
    if bad is None and field == "robust":  # None is least squares
        assert build(bad).robust is None
        return
    with pytest.raises(InputError) as info:
        build(bad)
    message = str(info.value)
    assert message.startswith(f"{field} must be one of ") and "\n" not in message


def test_records_store_the_member():
    params = fglocal.SolveParams(init="sdp", refiner="lm", robust="huber", region=RegionSettings(method="gaussian"))
    assert params.init is Initializer.SDP and params.refiner is Refiner.LM and params.robust is RobustLoss.HUBER
    assert params.region is not None and params.region.method is RegionMethod.GAUSSIAN
    assert params.robust_k_sigma == pytest.approx(1.345)


def _choices(parser: argparse.ArgumentParser, command: str, flag: str) -> tuple:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return tuple(next(a for a in sub._actions if flag in a.option_strings).choices)


@pytest.mark.parametrize("command, flag, option", [
    ("solve", "--robust", RobustLoss), ("track", "--robust", RobustLoss), ("sweep", "--robust", RobustLoss),
    ("solve", "--init", Initializer), ("solve", "--refiner", Refiner), ("plan", "--move", ProposeMove), ("track", "--move", ProposeMove),
])
def test_the_cli_offers_the_table(command, flag, option):
    assert _choices(build_parser(), command, flag) == option.names()


def test_every_option_is_in_the_table():
    assert {cls for cls in Option.__subclasses__()} == set(TABLE)
