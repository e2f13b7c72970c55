"""The host side: case files to typed specs, insertion, the driver loop, run files and the command line.

config.py, spec.py          case-file schema and validation -> an immutable CaseSpec with resolved values;
                            config.replace derives a variant (a sweep member)
insertion.py                overlap-free placement, at once or as a stream
initial_state.py            a case's Params, particles at t = 0, first capacities, stream
estimates.py                `jaxdem info`'s derived quantities, memory and run-time estimates and limits
driver.py, runner.py        the one host loop over a batch of B >= 1 members (run, sweep, resume); run_case
report.py                   the one post-run report: beds once, summary.json, analysis.json, figures
sweep.py, ensemble.py       sweeps and batched ensembles
processes.py                several processes (hosts) sharing a sweep: jax.distributed, shares, barriers
io.py, run_dir.py           run.h5, checkpoints, summary.json; run-directory safety, one writer per directory
interrupts.py               Ctrl-C as a request honoured at the next chunk boundary
studies.py, cli.py          the paper's mini studies; the `jaxdem` command
"""
