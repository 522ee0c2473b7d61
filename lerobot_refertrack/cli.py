"""Command-line conventions shared by every console script: ``--help`` exits 0; a bad argument exits 2 with one line
on stderr (``prog: error: ...``), no usage block and no traceback, before anything is written."""

from __future__ import annotations

import argparse
from collections.abc import Callable


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line on stderr, exit code 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def checked[T](parser: argparse.ArgumentParser, build: Callable[[], T]) -> T:
    """``build()``, with a ``ValueError`` / ``FileNotFoundError`` / ``FileExistsError`` from validating the arguments
    turned into the parser's one-line error (exit 2)."""
    try:
        return build()
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        parser.error(str(err))
