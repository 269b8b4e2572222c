"""The ``ram`` command: one dispatcher over every package's subcommands.

It sits in ``estimator`` because the dependencies point one way (ramdesign <- mapper <- estimator): only
here may all three be imported. Each package registers its own subcommands; registration imports nothing
heavy, so ``ram --help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys

COMMAND_MODULES = ("ramdesign.cli", "mapper.cli", "estimator.cli")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the main thread is, so a killed run cleans up exactly as an interrupted one."""


def _on_sigterm(signum, frame):
    raise Terminated()


class DefaultsHelp(argparse.RawDescriptionHelpFormatter):
    """Help lines end with the option's default where the text does not say it already (flags, and options
    without a default, have nothing to add)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text.lower() or action.default in (None, False, argparse.SUPPRESS) or action.required \
                or not action.option_strings:
            return text
        value = action.default
        if isinstance(value, (list, tuple)):
            value = ",".join(str(v) for v in value)
        return f"{text} (default {value})"


class OneLineParser(argparse.ArgumentParser):
    """Argument errors as one line on stderr (exit 2), pointing at --help instead of repeating the usage."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", DefaultsHelp)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    from ramdesign import __version__

    parser = OneLineParser(
        prog="ram", description="RAM toolkit: design, print, map and track a Rhombicuboctahedron ArUco Mapper.")
    parser.add_argument("--version", action="version", version=f"ram-toolkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue   # that package has no commands yet
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    import os

    # OpenCV's own warnings (video back-ends probing a missing camera...) would add lines to our one-line errors
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    # FFmpeg's own lines on a damaged video ("[mjpeg @ 0x...] overread 8"): fatal ones only; the commands say
    # what the damage means (VideoSource.check_complete)
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")
    # numpy's and scipy's OpenBLAS each start a thread a core that spins for a while after every call: the
    # commands' products are small (the heavy loops are compiled), so those threads only take CPU from the
    # frames' workers (ram map: 0.3-0.4 s of 6.6 s of CPU; the 2000-frame bundle adjustment no slower)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "run", None):
        parser.print_help()
        return 2
    from ramdesign.errors import UserError
    from ramdesign.provenance import set_command

    set_command(argv)
    import signal

    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return int(args.run(args) or 0)
    except UserError as e:
        print(f"ram {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        return _interrupted(args.command, e)
    except SystemError as e:
        # Ctrl-C inside a compiled (numba) kernel surfaces as "returned a result with an exception set"
        k = _interrupt_in(e)
        if k is None:
            raise
        return _interrupted(args.command, k)
    except ModuleNotFoundError as e:
        if e.name and e.name.split(".")[0] not in ("ramdesign", "mapper", "estimator"):
            print(f"ram {args.command}: error: the Python package {e.name} is missing from this installation: "
                  "reinstall the toolkit (pip install ram-toolkit, or make demo)", file=sys.stderr)
            return 1
        raise
    except Exception:
        # a bug: the traceback is for us, and the status must say it failed
        import traceback

        traceback.print_exc()
        return 1


def _interrupt_in(e: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (or Terminated) an exception was raised over, if any."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _interrupted(command: str, e: KeyboardInterrupt) -> int:
    how = "terminated" if isinstance(e, Terminated) else "interrupted"
    writes = command != "view"          # the viewer only serves; nothing to lose
    print(f"ram {command}: {how}" + ("; no output was written" if writes else ""), file=sys.stderr)
    return 143 if isinstance(e, Terminated) else 130


def run() -> None:
    """Console entry point: ``main``, then a quick exit.

    Every command has written and closed its outputs when ``main`` returns, so the interpreter's teardown
    (finalising numba's and OpenCV's modules, about 0.1 s) is skipped; standard streams are flushed first.
    Errors that escape ``main`` (a bug's traceback) take the normal exit.
    """
    import os

    code = main()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):      # a closed pipe (``| head``): nothing more to say
            pass
    os._exit(code)


if __name__ == "__main__":
    run()
