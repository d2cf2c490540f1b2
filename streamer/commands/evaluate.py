"""`artistream evaluate`: not implemented yet."""

from __future__ import annotations

from streamer.cli import add_config_arguments


def add_arguments(p) -> None:
    add_config_arguments(p)


def main(args) -> int:
    raise NotImplementedError("artistream evaluate is not implemented yet")
