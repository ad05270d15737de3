"""The tutorial (docs/tutorial.md) and its example (docs/examples/exo_minimal.py) against the code.

The example's shadow run is checked for what it demonstrates: the exoskeleton gets finite joint
commands of shape (4,), and the controller never enters a crossing phase on perception older than
``planner.max_perception_age_s``, while the same frames with fresh perception do start a crossing.
Every ``exocross`` command line of the tutorial's bash blocks must parse with the real CLI parser, and
the code it quotes from the example must still be in the example.
"""

import importlib.util
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from exocross.control import GaitPhase, gravity_torques
from exocross.control.joint_pid import leg_slice
from exocross.pipeline.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial.md"
EXAMPLE = ROOT / "docs" / "examples" / "exo_minimal.py"
CROSSING = (GaitPhase.CROSS_AFFECTED, GaitPhase.CROSS_ABLED)
QUOTE_MARK = re.compile(r"<!-- quoted from (\S+) -->\s*$")
"""Put right before a ```python block that quotes a file of the repository (lines left out as "    ...")."""


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("exo_minimal", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fresh_run(example):
    """The crossable box with fresh perception: a crossing starts within four frames."""
    return example.run_shadow(4, scene="one-box")


def _limit_s(run) -> float:
    return run.controller.config.planner.max_perception_age_s


def _assert_commands_sane(run, frames: int) -> None:
    torques = run.exo.torques_sent
    # one joint loop between each pair of decisions, each at least one control period
    assert len(torques) >= frames - 1
    for tau in torques:
        assert tau.shape == (4,)
        assert np.isfinite(tau).all()


def test_fresh_perception_starts_a_crossing_and_commands_are_sane(fresh_run):
    phases = [d.phase for d in fresh_run.decisions]
    assert len(phases) == 4
    assert GaitPhase.CROSS_AFFECTED in phases, [d.reason for d in fresh_run.decisions]
    first = phases.index(GaitPhase.CROSS_AFFECTED)
    crossing = fresh_run.decisions[first]
    assert crossing.side == fresh_run.controller.config.crossing.affected_side
    assert crossing.query_age_s <= _limit_s(fresh_run) and not crossing.query_reasons
    # the legs never move in shadow mode, so no heel strike comes: the crossing step did not land
    # beyond, a stop that needs a person
    after = fresh_run.decisions[first + 1:]
    assert after and all(d.phase == GaitPhase.STOP for d in after)
    assert after[0].latched == "affected leg did not land beyond the obstacle"
    _assert_commands_sane(fresh_run, 4)


def test_stale_perception_never_crosses_and_holds_against_gravity(example, fresh_run):
    # the same frames, each query asked later than the controller's age limit allows
    stale = example.run_shadow(4, scene="one-box", latency_s=_limit_s(fresh_run) + 0.05)
    assert all(d.query_age_s > _limit_s(stale) for d in stale.decisions)
    assert all(d.phase == GaitPhase.STOP for d in stale.decisions)
    assert stale.decisions[0].transitions == ("WALK -> STOP (stale perception)",)
    _assert_commands_sane(stale, 4)
    # holding the measured pose with no error: the joint loop sends gravity compensation alone
    q = stale.exo.angles_rad
    leg = stale.controller.config.leg
    holding = np.concatenate([gravity_torques(q[leg_slice(side)], leg) for side in ("left", "right")])
    for tau in stale.exo.torques_sent:
        np.testing.assert_allclose(tau, holding, atol=1e-9)


def test_withheld_frames_stop_the_gait_once_the_query_is_too_old(example):
    withheld = {0, 2, 3, 4, 5, 6}
    run = example.run_shadow(7, withheld, scene="one-box")
    limit = _limit_s(run)
    by_index = {d.index: d for d in run.decisions}
    assert [d.perceived for d in run.decisions] == [i not in withheld for i in range(7)]
    # no frame yet: nothing to act on
    assert by_index[0].phase == GaitPhase.STOP and "no frame yet" in by_index[0].query_reasons
    old = [d for d in run.decisions if d.query_age_s > limit]
    assert len(old) >= 2  # frame 0 and the end of the withheld run: the test is not vacuous
    for d in old:
        assert d.phase == GaitPhase.STOP and d.phase not in CROSSING
    assert any("stale perception" in t for d in old for t in d.transitions)
    # on young enough queries the controller went on acting
    assert any(d.phase != GaitPhase.STOP for d in run.decisions if d.query_age_s <= limit)
    _assert_commands_sane(run, 7)


def _fenced_blocks(text: str, language: str) -> list[tuple[int, str, str]]:
    """(line number, the text before it, body) of every ```language fenced block."""
    return [(text.count("\n", 0, match.start()) + 1, text[:match.start()], match.group(1))
            for match in re.finditer(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)]


def _shell_tokens(text: str) -> list[str]:
    lexer = shlex.shlex(text, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    lexer.commenters = "#"
    return list(lexer)


def _command_lines(block: str) -> list[list[str]]:
    """Each shell command in ``block`` as tokens: lines joined at a trailing backslash or inside an open
    quote, comments dropped, split at ``&&``, ``;``, ``|`` and redirections."""
    commands, pending = [], ""
    for line in block.replace("\\\n", " ").splitlines():
        pending = f"{pending}\n{line}" if pending else line
        try:
            tokens = _shell_tokens(pending)
        except ValueError:  # a quote still open: the command goes on on the next line
            continue
        pending = ""
        current: list[str] = []
        for token in tokens:
            if set(token) <= set("&|;<>"):
                commands.append(current)
                current = []
            else:
                current.append(token)
        commands.append(current)
    assert not pending, f"unclosed quote in: {pending}"
    return [c for c in commands if c]


def _invocations(program: str) -> list[tuple[int, list[str]]]:
    """(block line, arguments) of every command in the tutorial's bash blocks that runs ``program``."""
    found = []
    for line, _, block in _fenced_blocks(TUTORIAL.read_text(encoding="utf-8"), "bash"):
        for tokens in _command_lines(block):
            names = [Path(t).name for t in tokens]
            if program in names:
                found.append((line, tokens[names.index(program) + 1:]))
    return found


def test_every_exocross_command_in_the_tutorial_parses():
    parser = build_parser()
    invocations = _invocations("exocross")
    used = set()
    for line, args in invocations:
        try:
            parsed = parser.parse_args(args)
        except SystemExit:
            pytest.fail(f"docs/tutorial.md block at line {line}: `exocross {' '.join(args)}` does not parse")
        used.add(parsed.command)
    # the tutorial's steps: demo and recordings, live camera, config, simulator
    assert {"run", "record", "config", "simulate"} <= used, used


def test_every_example_command_in_the_tutorial_parses(example):
    parser = example.build_parser()
    invocations = _invocations("exo_minimal.py")
    assert invocations
    for line, args in invocations:
        try:
            parser.parse_args(args)
        except SystemExit:
            pytest.fail(f"docs/tutorial.md block at line {line}: `exo_minimal.py {' '.join(args)}` does not parse")


def test_code_the_tutorial_quotes_is_in_the_files_it_names():
    text = TUTORIAL.read_text(encoding="utf-8")
    quoted = []
    for line, before, body in _fenced_blocks(text, "python"):
        mark = QUOTE_MARK.search(before)
        if mark is not None:
            quoted.append((line, mark.group(1), body))
    assert "docs/examples/exo_minimal.py" in {path for _, path, _ in quoted}
    for line, path, body in quoted:
        source = (ROOT / path).read_text(encoding="utf-8").splitlines()
        for chunk in body.split("\n    ...\n"):
            lines = chunk.strip("\n").splitlines()
            # whole lines in a row: a quoted line cut short (a dropped comment, say) is a drift too
            found = any(source[k:k + len(lines)] == lines for k in range(len(source) - len(lines) + 1))
            assert found, f"docs/tutorial.md block at line {line} is not in {path}:\n{chunk}"
