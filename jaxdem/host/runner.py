"""From a validated case to a finished run: the run directory held and prepared, the host loop
(``driver.run_batch``), the post-run report (``report.report_run``).
"""
from __future__ import annotations

from jaxdem.host.driver import finished_run, run_batch
from jaxdem.host.estimates import check_resources
from jaxdem.host.report import report_run
from jaxdem.host.run_dir import prepare_run_dir, writing


def run_case(case, out_dir, resume=False, progress=None, make_figures=True, force=False, devices=None):
    """Run a validated case into ``out_dir``; return the summary dict.

    A directory that holds another run is refused (``run_dir.RunDirectoryError``)
    unless ``force`` (its run files are removed first). resume=True continues from
    ``out_dir/checkpoint.h5`` bit for bit; the case must be the stored one, except
    for a longer ``[run] duration`` (``config.check_resume``). Ctrl-C writes a
    checkpoint after the last completed chunk and raises ``driver.RunInterrupted``.
    The run itself is ``driver.run_batch`` with one member (``devices`` > 1: the column cut into
    that many z-slabs, one per local device, ``device.decomposition``); then the post-run report
    (``report.report_run``: the bed once, summary.json, analysis.json and the figures). The
    directory is held (``run_dir.writing``) throughout: a second command writing there is refused.
    Resuming a run that has nothing left to run changes nothing and returns its summary.
    """
    check_resources([case])
    with writing(out_dir, must_exist=resume):
        prepare_run_dir(out_dir, resume=resume, force=force)
        if resume:
            done = finished_run(case, out_dir)
            if done is not None:  # nothing left to run: nothing is rewritten
                return done
        summary = run_batch([case], [out_dir], resume=resume, progress=progress, devices=devices)[0]
        return report_run(out_dir, case, summary, figures=make_figures).summary
