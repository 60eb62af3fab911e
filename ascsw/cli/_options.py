"""The one CLI dialect: every option that more than one command takes in one sense is defined here, once.
(Options that name a command's own inputs and outputs, such as --bundle, --data, -o or --profile, and those whose
effect differs by command, such as --objective or --duration, are defined by the command, with its own help.)

- ``--precision`` and ``--backend`` take their choices from the contract (``auto`` lets the runtime choose);
  commands that compare several points (export, bench, frontier) take several values, space or comma separated,
  the others one.
- ``--sw on|off`` everywhere (``both`` where a command compares the two), with ``--sw-window``,
  ``--sw-tolerance``, ``--sw-kernel`` (and ``--sw-match-distance``) on top of the bundle's recommended setting.
- ``--input-size HxW`` is the network's input; ``--frame-size HxW`` the camera frame (or a rendered image).
- ``--format md|json`` (``csv`` where a table is written) chooses what is printed; ``--workers N`` is local
  processes (default: one per CPU core); ``--threads N`` inference threads.

Spellings replaced in this release keep working, with a deprecation message on stderr, until the next one.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Dict, List, Optional, Sequence

from ascsw.runtime.contract import AUTO, BACKEND_CHOICES, BACKENDS, PRECISION_CHOICES, PRECISIONS

SW_MODES = {"on": [True], "off": [False], "both": [False, True]}


class Several(argparse.Action):
    """One or more values, space or comma separated (``--precision fp32,int8`` or ``fp32 int8``), each checked
    against ``allowed`` (one AscswError naming the option, the value and the valid ones: the CLI's one message);
    ``auto`` alone means "not given" (the command's default)."""

    def __init__(self, option_strings, dest, allowed: Sequence[str] = (), noun: str = "value", **kwargs):
        self.allowed, self.noun = tuple(allowed), noun
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from ascsw.errors import AscswError

        items = [v for value in values for v in value.split(",") if v]
        bad = [v for v in items if v not in self.allowed]
        if bad or not items:
            raise AscswError(f"{option_string} {','.join(bad) or '(nothing)'} is not a {self.noun}; valid: "
                             f"{', '.join(self.allowed)}")
        setattr(namespace, self.dest, None if items == [AUTO] else list(dict.fromkeys(items)))


class _Deprecated(argparse.Action):
    """An old spelling: says what to write instead, then sets the new option's value (``const``: a fixed value
    for a flag; else the value given, passed through ``convert``)."""

    def __init__(self, option_strings, dest, instead: str = "", convert=None, **kwargs):
        self.instead, self.convert = instead, convert
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog}: warning: {option_string} is deprecated; write {self.instead} (the old spelling goes "
              "in the next release)", file=sys.stderr)
        if self.const is not None:
            value = self.const
        elif self.convert is not None:
            value = self.convert(values)
        else:
            value = values
        setattr(namespace, self.dest, value)


def deprecated(p: argparse.ArgumentParser, old: str, dest: str, instead: str, const: Any = None,
               convert=None, nargs: Any = None) -> None:
    """Keep ``old`` working for one release as another spelling of ``dest``; hidden from --help."""
    kwargs: Dict[str, Any] = {"nargs": 0} if const is not None else ({"nargs": nargs} if nargs else {})
    p.add_argument(old, dest=dest, action=_Deprecated, instead=instead, const=const, convert=convert,
                   help=argparse.SUPPRESS, **kwargs)


def add_precision(p: argparse.ArgumentParser, several: bool, default_help: str) -> None:
    """``--precision``: several (None = the command's default) or one (default auto)."""
    if several:
        p.add_argument("--precision", nargs="+", action=Several, allowed=PRECISION_CHOICES, noun="precision", metavar="PRECISION",
                       help=f"{', '.join(PRECISIONS)}, space or comma separated (default: {default_help})")
    else:
        p.add_argument("--precision", default=AUTO, choices=PRECISION_CHOICES,
                       help=f"artifact precision (default auto: {default_help})")


def add_backend(p: argparse.ArgumentParser, several: bool, default_help: str) -> None:
    """``--backend``: several (None = the command's default) or one (default auto)."""
    if several:
        p.add_argument("--backend", nargs="+", action=Several, allowed=BACKEND_CHOICES, noun="backend", metavar="BACKEND",
                       help=f"{', '.join(BACKENDS)}, space or comma separated (default: {default_help})")
    else:
        p.add_argument("--backend", default=AUTO, choices=BACKEND_CHOICES,
                       help=f"inference backend (default auto: {default_help})")


def add_sw(p: argparse.ArgumentParser, both: bool, match_distance: bool = False) -> None:
    """``--sw`` and the overrides of the recommended setting, read back by :func:`sw_overrides`."""
    if both:
        p.add_argument("--sw", default="both", choices=("on", "off", "both"),
                       help="score with the Sliding Window filter, without it, or both (default)")
    else:
        p.add_argument("--sw", default="on", choices=("on", "off"), help="run the Sliding Window filter (default on)")
        deprecated(p, "--no-sw", "sw", "--sw off", const="off")
    p.add_argument("--sw-window", type=int, help="default: the bundle's recommended value, else the paper's 55")
    p.add_argument("--sw-tolerance", type=int, help="default: the bundle's recommended value, else the paper's 10")
    p.add_argument("--sw-kernel", type=int, nargs=2, metavar=("ROWS", "COLS"),
                   help="default: the recommended one, else 1 1")
    if match_distance:
        p.add_argument("--sw-match-distance", type=float, metavar="PX",
                       help="default: the recommended value, else 0.05 x the mask diagonal")


def sw_bounds() -> Dict[str, Any]:
    """The SW options' ranges (the contract's, for SWSettings in a bundle), for check_bounds at a command's start:
    a bad --sw-kernel is the option's message, not the bundle format's "re-export the bundle or fix the file"."""
    from ascsw.cli._common import Bound
    from ascsw.runtime.contract import SW_MAX_KERNEL, SW_MAX_WINDOW

    return {"sw_window": Bound(1, SW_MAX_WINDOW, why="frames of history"),
            "sw_tolerance": Bound(0, SW_MAX_WINDOW, why="frames of the window"),
            "sw_kernel": Bound(1, SW_MAX_KERNEL, why="the kernel's rows and columns, each"),
            "sw_match_distance": Bound(0.0, 1e5, integer=False, low_open=True, unit="pixels")}


def sw_overrides(args: argparse.Namespace) -> Dict[str, Any]:
    """The SW options given, as the overrides ``ascsw.runtime.pipeline.sw_settings`` puts on a base setting."""
    given = {"window": args.sw_window, "tolerance": args.sw_tolerance,
             "kernel": tuple(args.sw_kernel) if args.sw_kernel else None,
             "match_distance": getattr(args, "sw_match_distance", None)}
    return {k: v for k, v in given.items() if v is not None}


def corpus_sw(bundle_dir: Optional[str], args: argparse.Namespace, paper: bool = False) -> Dict[str, Any]:
    """The filter options a corpus is scored or replayed with: the bundle's recommended setting (the paper's
    with ``paper`` or without one bundle), the options given on top."""
    from ascsw.runtime.pipeline import sw_settings

    recommended = None
    if bundle_dir and not paper:
        from ascsw.runtime.bundle import Bundle

        recommended = Bundle(bundle_dir).manifest.metadata.sw_settings
    return sw_settings(recommended, sw_overrides(args)).filter_options()


def add_input_size(p: argparse.ArgumentParser, default_help: str, several: bool = False) -> None:
    """``--input-size HxW``: the network's input (several where a command compares sizes)."""
    p.add_argument("--input-size", nargs="+" if several else None, metavar="HxW",
                   help=f"network input HEIGHTxWIDTH, multiples of 16 (default: {default_help})")


def add_frame_size(p: argparse.ArgumentParser, default: Optional[str], help_text: str) -> None:
    """``--frame-size HxW``: the camera frame (or the rendered image); ``--resolution`` its old spelling."""
    p.add_argument("--frame-size", default=default, metavar="HxW", help=help_text)
    deprecated(p, "--resolution", "frame_size", "--frame-size HxW")


def add_format(p: argparse.ArgumentParser, choices: Sequence[str] = ("md", "json")) -> None:
    p.add_argument("--format", default=choices[0], choices=tuple(choices),
                   help=f"what to print (default {choices[0]})")


def add_workers(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help=f"local processes for {what} (default: one per CPU core)")


def add_corpus(p: argparse.ArgumentParser, corpus_help: str, ray_help: str) -> None:
    """--corpus SPEC..., --recording-timeout and --ray (see ascsw/cli/_corpus.py)."""
    p.add_argument("--corpus", nargs="+", metavar="SPEC", help=corpus_help)
    p.add_argument("--recording-timeout", type=float, metavar="SECONDS",
                   help="with --corpus: a recording taking longer is stopped and reported failed (default: none)")
    p.add_argument("--ray", metavar="ADDRESS", help=ray_help)


def refuse_corpus_only(args: argparse.Namespace) -> None:
    """Outside a --corpus run, the options that only shape one are refused rather than ignored."""
    if not args.corpus and args.recording_timeout is not None:
        from ascsw.errors import AscswError

        raise AscswError("--recording-timeout bounds each recording of a --corpus run: add --corpus SPEC, or drop it")


def add_force_quiet(p: argparse.ArgumentParser, replaced: str) -> None:
    """--force (outputs are written atomically and replace existing ones only with it) and -q."""
    p.add_argument("--force", action="store_true", help=f"replace {replaced}")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or progress lines")


def add_expect_sha256(p: argparse.ArgumentParser, help_text: str) -> None:
    p.add_argument("--expect-sha256", metavar="SHA256", help=help_text)


def add_colour_topic(p: argparse.ArgumentParser, help_text: Optional[str] = None) -> None:
    p.add_argument("--colour-topic", "--color-topic", dest="colour_topic", help=help_text)


def add_threads(p: argparse.ArgumentParser, default_help: str) -> None:
    p.add_argument("--threads", type=int, help=f"inference threads (default: {default_help})")


def sw_modes(args: argparse.Namespace) -> List[bool]:
    """``--sw`` as the SW settings to run: [False], [True] or both."""
    return SW_MODES[args.sw]
