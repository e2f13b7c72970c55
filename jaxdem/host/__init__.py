"""The host side: case files to typed specs, insertion, the driver loop, run files and the command line.

config.py, spec.py          case-file schema and validation -> an immutable CaseSpec with resolved values
insertion.py                overlap-free placement, at once or as a stream
runner.py, driver.py        the one host loop over a batch of B >= 1 members: run, sweep, resume
sweep.py, ensemble.py       sweeps (members by spec.replace) and batched ensembles
processes.py                several processes (hosts) sharing a sweep: jax.distributed, shares, barriers
io.py, run_dir.py           run.h5, checkpoints, summary.json; run-directory safety
studies.py, cli.py          the paper's mini studies; the `jaxdem` command
"""
