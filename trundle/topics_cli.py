"""`trundle topics`: print the topic table (markdown) for a namespace."""

from __future__ import annotations

import argparse

from trundle.topics import markdown_table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trundle topics", description=__doc__)
    parser.add_argument("--namespace", default="robot")
    args = parser.parse_args(argv)
    print(markdown_table(args.namespace))
    return 0
