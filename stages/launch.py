"""``make reproduce``'s launcher: several experiments side by side from one set of imports.

``python -m stages.launch --foreground improved --nice 10 paper improved helix -- ARGS...`` runs
``stages.reproduce experiment=<e> artifacts_dir=<dir>/<e> ARGS...`` for each experiment, as
``make reproduce`` did with one ``python`` process per experiment, with two differences:

- The heavy modules (torch, python-control, matplotlib, the stages) are imported once, here,
  and each experiment runs in a child forked from this process. Importing them cost about
  3.4 CPU seconds per process, a tenth of a cold run's CPU time on two cores. Nothing numeric
  runs before the fork (no thread pool of torch or OpenMP is started here), and each child sets
  up Hydra and its thread counts as a fresh process would, so the artifacts are byte-identical.
- Before any of that, each experiment's stat stamp (:mod:`stages._stamp`) is checked; an
  experiment with nothing to do prints its ``up to date`` lines and is not started, and when
  none has anything to do nothing heavy is imported at all.

The foreground experiment keeps the terminal (its progress bars) and the normal priority; the
others run at ``nice`` ``--nice`` with their stdout and stderr lines prefixed ``[<name>] ``.

Each child runs in its own process group, so a Ctrl-C at the terminal reaches the launcher
alone, which passes it on (SIGINT or SIGTERM, once) to every experiment still running; each
stops its running stage, whose previous outputs stay, and the launcher waits for all of them.
A child also gets SIGTERM if the launcher itself dies. Every experiment that failed, was
stopped or was killed is named in one line on stderr. The exit status is 130 (143) after
SIGINT (SIGTERM), else the first non-zero status of a child (a stage's user error: 2; killed by
a signal: 128 + its number), or 0.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import selectors
import signal
import sys
from pathlib import Path

from stages import _stamp


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m stages.launch", usage="%(prog)s [options] EXPERIMENT... [-- OVERRIDE...]",
        description="Run stages.reproduce for several experiments side by side (make reproduce).",
        epilog="Hydra overrides after -- go to every experiment, e.g. -- seed=1 evaluate.figures=false.")
    parser.add_argument("experiments", nargs="+", help="experiment names (conf/experiment/)")
    parser.add_argument("--foreground", help="the experiment that keeps the terminal and priority "
                                             "(default: the last)")
    parser.add_argument("--nice", type=int, default=10, help="niceness of the other experiments")
    parser.add_argument("--artifacts", default="artifacts",
                        help="each experiment writes into ARTIFACTS/<experiment>")
    cut = argv.index("--") if "--" in argv else len(argv)
    args = parser.parse_args(argv[:cut])
    args.overrides = argv[cut + 1:]
    if args.foreground is None:
        args.foreground = args.experiments[-1]
    if args.foreground not in args.experiments:
        parser.error(f"--foreground {args.foreground!r} is not one of the experiments")
    return args


def experiment_argv(name: str, artifacts: str, overrides: list[str]) -> list[str]:
    """The ``stages.reproduce`` arguments of one experiment."""
    return [f"experiment={name}", f"artifacts_dir={Path(artifacts) / name}", *overrides]


def _prefixed(name: str, text: str) -> str:
    return "".join(f"[{name}] {line}\n" for line in text.splitlines())


def _import_heavy() -> None:
    """What the stages import on the way (done lazily in a single stage's process)."""
    import control  # noqa: F401
    import torch  # noqa: F401

    import stages.reproduce  # noqa: F401
    from pipeline import plots

    plots.preload()


def _child(argv: list[str], nice: int, out_fd: int | None) -> int:
    """Body of a forked child: one experiment's ``stages.reproduce``; returns its exit status."""
    if nice:
        os.nice(nice)
    if out_fd is not None:
        os.dup2(out_fd, 1)
        os.dup2(out_fd, 2)
        os.close(out_fd)
    from stages import reproduce

    sys.argv = ["stages.reproduce", *argv]
    try:
        reproduce.main()
        status = 0
    except SystemExit as stop:
        if stop.code is None or isinstance(stop.code, int):
            status = stop.code or 0
        else:
            print(stop.code, file=sys.stderr)
            status = 1
    except KeyboardInterrupt:
        status = 130
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    return status


def _die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent dies (Linux; elsewhere a
    no-op): a launcher killed outright must not leave experiments running."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(argv: list[str], nice: int, prefixed: bool) -> tuple[int, int | None]:
    """Fork a child running ``argv``; returns its pid and the read end of its output pipe."""
    read_fd, write_fd = os.pipe() if prefixed else (None, None)
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    pid = os.fork()
    if pid == 0:
        status = 1
        try:
            # Signals come from the launcher only (once), never twice from the terminal too.
            signal.signal(signal.SIGINT, signal.default_int_handler)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.setpgid(0, 0)
            _die_with_parent()
            if read_fd is not None:
                os.close(read_fd)
            status = _child(argv, nice, write_fd)
        finally:
            os._exit(status)
    if write_fd is not None:
        os.close(write_fd)
    return pid, read_fd


def _relay(pipes: dict[int, str]) -> None:
    """Copy each pipe's lines to stdout, prefixed with its experiment's name, until all close."""
    selector = selectors.DefaultSelector()
    pending = {}
    for fd, name in pipes.items():
        selector.register(fd, selectors.EVENT_READ, name)
        pending[fd] = b""
    while pending:
        for key, _ in selector.select():
            fd, name = key.fd, key.data
            data = os.read(fd, 1 << 16)
            if not data:
                selector.unregister(fd)
                os.close(fd)
                if pending[fd]:
                    _write(f"[{name}] ".encode() + pending.pop(fd) + b"\n")
                else:
                    pending.pop(fd)
                continue
            *lines, pending[fd] = (pending[fd] + data).split(b"\n")
            if lines:
                _write(b"".join(f"[{name}] ".encode() + line + b"\n" for line in lines))


def _write(data: bytes) -> None:
    with contextlib.suppress(BrokenPipeError):
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()


def main(argv: list[str] | None = None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    runs = {}
    for name in args.experiments:
        exp_argv = experiment_argv(name, args.artifacts, args.overrides)
        captured = io.StringIO()
        with contextlib.redirect_stdout(captured):
            done = _stamp.up_to_date(exp_argv)
        if done:
            text = captured.getvalue()
            sys.stdout.write(text if name == args.foreground else _prefixed(name, text))
            sys.stdout.flush()
        else:
            runs[name] = exp_argv
    if not runs:
        return 0
    _import_heavy()
    children: dict[int, str] = {}
    pipes: dict[int, str] = {}
    received: list[int] = []
    signalled: set[int] = set()

    def forward(signum: int, frame: object) -> None:
        """Pass the first signal on to each child, once."""
        received.append(signum)
        for pid in set(children) - signalled:
            signalled.add(pid)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, received[0])

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    # The others first, so that they start working while the foreground one sets up.
    for name in sorted(runs, key=lambda n: n == args.foreground):
        if received:
            break
        background = name != args.foreground
        pid, fd = _spawn(runs[name], args.nice if background else 0, background)
        children[pid] = name
        if fd is not None:
            pipes[fd] = name
    if received:
        forward(received[0], None)  # a child forked while the signal was handled
    _relay(pipes)
    codes = {}
    for pid, name in children.items():
        _, code = os.waitpid(pid, 0)
        codes[name] = os.waitstatus_to_exitcode(code)
    return _report(codes, [n for n in runs if n not in codes], received[0] if received else None)


def _report(codes: dict[str, int], not_started: list[str], signum: int | None) -> int:
    """Name, on stderr, each experiment that failed, was stopped or killed; the exit status."""
    status = 0
    for name, code in codes.items():
        if code in (130, 143) and signum is not None:
            line = f"{name}: stopped; its running stage left its previous outputs as they were"
        elif code < 0:
            line = f"error: experiment {name} was killed by {signal.Signals(-code).name}"
        elif code:
            line = f"error: experiment {name} failed (exit status {code})"
        else:
            continue
        print(line, file=sys.stderr)
        if not status:
            status = 128 - code if code < 0 else code
    if signum is not None:
        done = [n for n, c in codes.items() if c == 0]
        print(f"{'interrupted' if signum == signal.SIGINT else 'terminated'}: "
              f"{len(codes) - len(done)} experiment(s) stopped"
              + (f", {', '.join(done)} had finished" if done else "")
              + (f", {', '.join(not_started)} never started" if not_started else ""), file=sys.stderr)
        return 128 + signum
    return status


if __name__ == "__main__":
    sys.exit(main())
