"""``python -m hil``: run firmware and plant together, in one process or over a CAN bus.

Each subcommand lives in its own module, which provides ``add_arguments(parser)`` and
``run(args) -> int``; this file only dispatches.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

SUBCOMMANDS = {
    # name: (module, help)
    "sim": ("hil.sim_command", "closed loop in one process, no bus"),
    "list": ("hil.list_command", "list the scenarios"),
    "run": ("hil.run_command", "firmware and plant as processes on a CAN bus"),
    "busload": ("hil.busload", "CAN bus load of the DBC at the loop rate"),
    "faults": ("hil.faults_command", "the fault campaign: every fault, several moments, each law"),
    "fuzz": ("hil.fuzz_command", "fuzz the firmware's frame handler and the valve driver"),
    "console": ("hil.console_command", "the operator's console in the browser (--sim: with a simulated bench)"),
    "identify": ("hil.identify_command", "commissioning: identify the valve, fluid, friction and load under the supervisor"),
    "report": ("hil.report_command", "the seed's study reproduced and ours beside it: one HTML page"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m hil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # not built yet
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(cmd)
        cmd.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `python -m hil list | head`: the reader has gone, nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
