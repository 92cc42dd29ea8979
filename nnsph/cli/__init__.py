"""The `nnsph` command line: the only place that parses arguments and paths."""
