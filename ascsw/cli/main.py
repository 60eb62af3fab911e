"""ascsw: one command with the tools as subcommands (`ascsw export ...` = `ascsw-export ...`)."""
from __future__ import annotations

import importlib
import sys
from typing import List, Optional

COMMANDS = ("info", "data", "train", "export", "run", "bench", "eval", "frontier", "node")


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: ascsw {{{','.join(COMMANDS)}}} ...   (each is also ascsw-NAME)", file=sys.stderr)
        if argv and argv[0] in ("-h", "--help"):
            return 0
        if argv:
            print(f"ascsw: error: no command {argv[0]!r}; one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return importlib.import_module(f"ascsw.cli.{argv[0]}").main(argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
