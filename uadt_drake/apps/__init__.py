"""The ``uadt-drake`` subcommands, one module each (``panda-sim-driver`` in panda_sim_driver.py),
each with ``main(args) -> int`` taking the parsed command line (uadt_drake.cli) and returning
the exit code; ``surgeon-bridge`` parses its own arguments, so its ``main`` takes the list.
A module here imports only the layers below (not another subcommand's module, but for
sim.py using interactive.py, the browser-console loop of ``sim --interactive``)."""
