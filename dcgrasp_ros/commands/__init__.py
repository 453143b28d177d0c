"""Sub-commands of the `dcgrasp` CLI. Each module exposes `add_parser(subparsers)` and
`run(args) -> int`; `dcgrasp_ros.cli` imports them lazily."""
