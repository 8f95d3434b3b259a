"""Every fenced ``skidbench`` command of README.md and docs/*.md runs as written.

Each command is found in the Markdown (any fenced block; ``\\`` continuations
joined, ``$ `` prompts and ``# comments`` dropped), run in-process through the
CLI's ``main(argv)`` in a scratch working directory of its document (so
``--out runs/...`` lands there, and a later command sees an earlier one's
files), and fails the test on a non-zero exit. A command ending in ``&`` is a
peer started in the background (a subprocess) for the command after it, and
stopped with SIGTERM once that one is done; it must exit 0 too.

Shortening rule (what is added, never what is changed in meaning):
- a command that opens a bus gets the 0.5 s manoeuvre of SHORT_MANOEUVRE as
  ``--set`` for every key it does not set itself (lockstep bus runs take about
  1 s per simulated second; the direct loop and the fault matrix's own 0.8 s
  manoeuvre are fast enough as written);
- ``--samples N`` becomes at most MAX_SAMPLES (added when absent: a scenario's
  ``[montecarlo]`` section may ask for 400), and a campaign without
  ``--workers``/``--scheduler`` runs in this process (``--workers 0``);
- the fault matrix (``faults``) runs its first MAX_FAULTS faults when it names
  none, for controller B when it names none, in this process (``--workers 1``);
- ``--duration S`` becomes at most MAX_DURATION seconds;
- ``--quiet`` where the command takes it.
Figures are not drawn (``Figure.savefig`` writes a 1-pixel PNG): what they show
is tested in test_plots_report.py and the campaign tests; here it is the
commands. A command documented as ending otherwise says so in the comment line
above it or after it (``exits 1``); the test expects that exit code. A command
repeated word for word (README.md and a doc) runs once.
Skipped, each with its reason (``pytest -rs`` lists them): a command on an
interface that needs hardware (anything but the bench's local ones), one that
needs a Dask scheduler on another host (``--scheduler``), a ``plant`` or
``controller`` alone without its peer started before it (or configured for an
adapter in python-can's configuration).
"""

from __future__ import annotations

import argparse
import re
import shlex
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import wait_until_on_bus
from skidbench.bench.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHORT_MANOEUVRE = {"motion.L1": "0.02", "motion.L2": "0.02", "motion.R_t": "1.0",
                   "motion.phi": "0.05", "motion.v_d": "0.2", "motion.a_max": "4.0",
                   "motion.eps_max": "8.0", "motion.settle_time": "0.1"}
MAX_SAMPLES = 1
MAX_DURATION = 0.5
MAX_FAULTS = 2
EXPECTED_EXIT = re.compile(r"\bexits (\d+)\b")
TINY_PNG = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
    "1f15c4890000000d49444154789c6360000002000154a24f5d0000000049454e44ae426082")
LOCAL_INTERFACES = frozenset({"virtual", "skidbench", "skidbench-unix", "udp_multicast"})
"""Interfaces that need no hardware (everything else, e.g. socketcan or pcan, does)."""
PEER_READY_S = 60.0
FENCE = re.compile(r"^(```|~~~)[^\n]*\n(.*?)^\1[ \t]*$", flags=re.S | re.M)


@dataclass
class Example:
    """One documented command (with the background peers started just before it)."""

    document: str
    line: int
    argv: list[str]  # without the leading "skidbench"
    peers: list[list[str]] = field(default_factory=list)
    exit_code: int = 0  # as documented ("exits N" in its comment)

    @property
    def label(self) -> str:
        return f"{self.document}:{self.line}: skidbench {' '.join(self.argv)}"


def fenced_commands(path: Path) -> list[Example]:
    """The ``skidbench`` commands in the fenced blocks of one Markdown file, in order."""
    text = path.read_text()
    found: list[Example] = []
    peers: list[list[str]] = []
    for block in FENCE.finditer(text):
        first_line = text.count("\n", 0, block.start(2)) + 1
        lines = block.group(2).split("\n")
        i = 0
        comment = ""  # the comment lines just above a command
        while i < len(lines):
            start = i
            command = lines[i]
            if command.strip().startswith("#"):
                comment += command
                i += 1
                continue
            while command.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                command = command.rstrip()[:-1] + " " + lines[i]
            i += 1
            command = command.strip().removeprefix("$ ")
            above, comment = comment, ""
            if not re.match(r"skidbench(\s|$)", command):
                continue
            words = shlex.split(command, comments=True)[1:]
            if words and words[-1] == "&":
                peers.append(words[:-1])
                continue
            told = EXPECTED_EXIT.search(above + command.partition(" #")[2])
            found.append(Example(_name(path), first_line + start, words, peers,
                                 int(told.group(1)) if told else 0))
            peers = []
    assert not peers, f"{path.name}: a background command with nothing after it"
    return found


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name


def all_examples() -> list[Example]:
    return [ex for doc in DOCUMENTS for ex in fenced_commands(doc)]


def first_of_each(examples: list[Example]) -> dict[int, Example]:
    """{index: the earlier example} of every example repeated word for word."""
    seen: dict[str, Example] = {}
    repeated = {}
    for i, ex in enumerate(examples):
        key = repr((ex.argv, ex.peers))
        if key in seen:
            repeated[i] = seen[key]
        else:
            seen[key] = ex
    return repeated


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in build_parser()._actions
                  if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings}


def _value(argv: list[str], *names: str) -> str | None:
    """The value of the last of ``names`` in argv (``--x V`` or ``--x=V``), None if absent."""
    value = None
    for i, word in enumerate(argv):
        for name in names:
            if word == name and i + 1 < len(argv):
                value = argv[i + 1]
            elif word.startswith(name + "=") and name.startswith("--"):
                value = word.split("=", 1)[1]
    return value


def skip_reason(ex: Example) -> str | None:
    """Why a documented command cannot run here, or None."""
    for argv in [*ex.peers, ex.argv]:
        interface = _value(argv, "-i", "--interface", "--bus")
        if interface is not None and interface not in LOCAL_INTERFACES:
            return f"needs a CAN adapter ({interface})"
        if _value(argv, "--scheduler") is not None:
            return "needs a running Dask scheduler on another host"
    command = ex.argv[0] if ex.argv else ""
    if command in ("plant", "controller"):
        if _value(ex.argv, "-i", "--interface", "--bus") is None:
            return "the adapter comes from python-can's configuration (~/.canrc)"
        if command == "plant":
            return "the emulated robot alone runs until Ctrl-C (a peer for a controller)"
        if not any(p and p[0] == "plant" for p in ex.peers):
            return "needs the emulated robot as a peer process"
    return None


def shorten(argv: list[str]) -> list[str]:
    """The command with the additions of the module's shortening rule."""
    if not argv:
        return argv
    parser = _subcommands().get(argv[0])
    if parser is None:
        return argv
    options = _options(parser)
    out = list(argv)
    if "--samples" in options:
        samples = _value(out, "--samples")
        n = MAX_SAMPLES if samples is None else min(int(samples), MAX_SAMPLES)
        out = _drop(out, "--samples") + ["--samples", str(n)]
    if "--duration" in options and _value(out, "--duration") is not None:
        seconds = min(float(_value(out, "--duration")), MAX_DURATION)
        out = _drop(out, "--duration") + ["--duration", str(seconds)]
    if argv[0] == "montecarlo" and _value(out, "--workers", "--scheduler") is None:
        out += ["--workers", "0"]
    if argv[0] == "faults":
        from skidbench.bench.faults.matrix import fault_names

        if _value(out, "--faults") is None:
            out += ["--faults", ",".join(fault_names()[:MAX_FAULTS])]
        if _value(out, "--controllers") is None:
            out += ["--controllers", "B"]
        if _value(out, "--workers") is None:
            out += ["--workers", "1"]
    if "--interface" in options and "--set" in options and "--direct" not in out:
        given = " ".join(out)
        out += [x for key, v in SHORT_MANOEUVRE.items()
                if not re.search(rf"(^|\s|=|'){re.escape(key)}(=|\[)", given)
                for x in ("--set", f"{key}={v}")]
    if "--quiet" in options and "--quiet" not in out:
        out.append("--quiet")
    return out


def _drop(argv: list[str], name: str) -> list[str]:
    """argv without ``name`` and its value."""
    out: list[str] = []
    skip = False
    for word in argv:
        if skip:
            skip = False
        elif word == name:
            skip = True
        elif not word.startswith(name + "="):
            out.append(word)
    return out


EXAMPLES = all_examples()
REPEATED = first_of_each(EXAMPLES)


@pytest.fixture(scope="module")
def workdirs() -> dict[str, Path]:
    """One scratch working directory per document, shared by its commands in order."""
    return {}


def _start_peer(argv: list[str], cwd: Path) -> subprocess.Popen:
    peer = subprocess.Popen([sys.executable, "-m", "skidbench", *shorten(argv)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until_on_bus(peer, PEER_READY_S)  # bounded: a silent peer fails, never hangs
    return peer


def _no_drawing(monkeypatch) -> None:
    """Figures saved as a 1-pixel PNG instead of drawn (what they show is tested elsewhere)."""
    import matplotlib.figure

    def save(fig, fname, *args, **kwargs) -> None:
        if hasattr(fname, "write"):
            fname.write(TINY_PNG)
        else:
            Path(fname).write_bytes(TINY_PNG)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", save)


@pytest.mark.slow
@pytest.mark.subprocess
@pytest.mark.parametrize("index", range(len(EXAMPLES)),
                         ids=[ex.label[:90] for ex in EXAMPLES])
def test_the_documented_command_runs(index, workdirs, tmp_path_factory, monkeypatch,
                                     capsys) -> None:
    ex = EXAMPLES[index]
    reason = skip_reason(ex)
    if reason is not None:
        pytest.skip(f"{ex.label}: {reason}")
    if index in REPEATED:
        pytest.skip(f"{ex.label}: the same command as {REPEATED[index].document}:"
                    f"{REPEATED[index].line}")
    _no_drawing(monkeypatch)
    cwd = workdirs.setdefault(ex.document, tmp_path_factory.mktemp("doc"))
    monkeypatch.chdir(cwd)
    # skidbench-unix channels of this test's own (the peer inherits it)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(cwd))
    peers = [_start_peer(p, cwd) for p in ex.peers]
    try:
        try:
            code = main(shorten(ex.argv))
        except SystemExit as stop:  # argparse's own exits: --version, --help
            code = stop.code if isinstance(stop.code, int) else 2
    finally:
        for peer in peers:
            peer.send_signal(signal.SIGTERM)
    err = capsys.readouterr().err
    assert code == ex.exit_code, f"{ex.label}\nexit {code}: {err[-2000:]}"
    assert "internal error" not in err, err[-2000:]
    for argv, peer in zip(ex.peers, peers, strict=True):
        _, peer_err = peer.communicate(timeout=60)
        assert peer.returncode == 0, f"peer skidbench {' '.join(argv)}: {peer_err[-2000:]}"


# ------------------------------------------------------------- the finder itself
def test_the_finder_reads_continuations_prompts_comments_and_peers(tmp_path) -> None:
    doc = tmp_path / "x.md"
    doc.write_text("text `skidbench inline` is not fenced\n\n```\n"
                   "# a comment line\n"
                   "$ skidbench run --controller B \\\n    --out runs/b   # two lines\n"
                   "# stops: exits 1\nskidbench run --controller D --out runs/d\n"
                   "skidbench plant --interface skidbench-unix &\n"
                   "skidbench controller --controller A --interface skidbench-unix\n"
                   "dask worker tcp://HOST:8786\n```\n\n~~~sh\nskidbench params\n~~~\n")
    found = fenced_commands(doc)
    assert [(e.line, e.argv, e.peers, e.exit_code) for e in found] == [
        (5, ["run", "--controller", "B", "--out", "runs/b"], [], 0),
        (8, ["run", "--controller", "D", "--out", "runs/d"], [], 1),
        (10, ["controller", "--controller", "A", "--interface", "skidbench-unix"],
         [["plant", "--interface", "skidbench-unix"]], 0),
        (15, ["params"], [], 0)]
    assert first_of_each(found + found[:1]) == {len(found): found[0]}


def test_the_shortening_rule() -> None:
    run = shorten(["run", "--controller", "B", "--set", "motion.v_d=0.5", "--out", "o"])
    assert "motion.v_d=0.5" in run and "motion.v_d=0.2" not in run
    assert "motion.L1=0.02" in run and run[-1] == "--quiet"
    mc = shorten(["montecarlo", "--samples", "200", "--out", "o"])
    assert _value(mc, "--samples") == str(MAX_SAMPLES) and _value(mc, "--workers") == "0"
    assert "--set" not in mc  # the direct loop: as written
    assert _value(shorten(["openloop", "--voltage=1,1,1,1", "--duration", "6", "--out", "o"]),
                  "--duration") == "0.5"
    assert "--set" not in shorten(["sweep", "--param", "motion.R_t", "--values", "1", "--direct",
                                   "--out", "o"])


def test_hardware_and_remote_commands_are_skipped_with_a_reason() -> None:
    def reason(text: str, peers: tuple[str, ...] = ()) -> str | None:
        return skip_reason(Example("x.md", 1, shlex.split(text),
                                   [shlex.split(p) for p in peers]))

    assert reason("plant -i socketcan -c can0") == "needs a CAN adapter (socketcan)"
    assert reason("montecarlo --scheduler tcp://h:8786 --out o").startswith("needs a running")
    assert reason("controller --controller A --interface skidbench-unix").endswith("peer process")
    assert reason("controller --controller A --interface skidbench-unix",
                  ("plant --interface skidbench-unix",)) is None
    assert reason("run --controller A --out o") is None


def test_every_document_with_commands_is_seen() -> None:
    documents = {ex.document for ex in EXAMPLES}
    assert "README.md" in documents and "docs/CAN_BENCH.md" in documents
    assert sum(skip_reason(ex) is None for ex in EXAMPLES) >= 5
