"""Command-line options shared by tests whose subject is not the optimiser."""

#: Dense Adam's training program compiles in about a third of the lazy optimiser's time
#: (the tiny preset: 1.6 s against 4.7 s), so tests of run files, signals, sweeps and
#: devices train with it. The default (lazy) optimiser stays under the tests of the
#: optimisers, of learning, of a chunked run against one scan, of the SIGKILL resume and
#: of the default placement across processes.
DENSE_ADAM = ["--optimizer", "adam_dense"]
