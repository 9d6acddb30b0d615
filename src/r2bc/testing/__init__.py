"""What the tests and the benchmarks share, importable from both without path tricks: the literal reference
loops (literal_r2bc, literal_turns), a fake rosbridge server and the deployment fault scenarios built on it,
the studio's test client, the browser's stubs, the process table, the import graph, and the optional-extra
helpers. Not used by r2bc itself."""
