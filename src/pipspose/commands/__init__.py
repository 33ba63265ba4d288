"""Command groups of the ``pipspose`` CLI, registered in this order (explicit, no
decorator registry)."""

from __future__ import annotations

from pipspose.commands import (
    calibrate_cmd,
    data_cmd,
    demo_cmd,
    eval_cmd,
    experiment_cmd,
    inspect_cmd,
    predict_cmd,
    report_cmd,
    train_cmd,
)

COMMAND_GROUPS = [
    demo_cmd.add_parser,
    data_cmd.add_parser,
    train_cmd.add_parser,
    eval_cmd.add_parser,
    calibrate_cmd.add_parser,
    predict_cmd.add_parser,
    report_cmd.add_parser,
    inspect_cmd.add_parser,
    experiment_cmd.add_parser,
]
