"""Command line: ``jaxdem run | sweep | analyze | plot | info | demo | keys``.

User errors (a bad case, a directory that holds another run, an unreadable
run file) end with one line on stderr and exit code 2; a run that blows up or
cannot insert its particles, exit code 3; Ctrl-C during a run, a checkpoint
and exit code 130. ``--debug`` (or ``JAXDEM_DEBUG=1``) shows full tracebacks.
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import sys
from importlib import resources

import jaxdem
from jaxdem.host.strict_json import strict_json

from jaxdem.host import interrupts  # no JAX import: main() defers Ctrl-C before JAX starts

# The commands import what they use inside the functions: JAX and the engine take a second or two to import,
# and the command must take Ctrl-C (interrupts.deferred) and answer --help before that.

DEMO_NAME = "demo_stream_cubes"  # [run] name of the embedded demo case: `jaxdem demo` replaces only its own runs


def _demo_case_path():
    return str(resources.files("jaxdem") / "cases" / "demo_stream_cubes.toml")


class ShowDefaults(argparse.HelpFormatter):
    """Help that ends each option's text with its default where it has one to show (not for a required
    option, a flag that is off, an empty list, None, or a help that already names its default)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (not action.option_strings or action.required or "default" in text
                or action.default in (None, False, [], argparse.SUPPRESS)):
            return text
        return text + " (default: %(default)s)"


def parser():
    """The `jaxdem` argument parser (every command and option; the CLI page of the docs is its help)."""
    ap = argparse.ArgumentParser(prog="jaxdem", description="Differentiable DEM for fine, cohesive powders",
                                 formatter_class=ShowDefaults)
    ap.add_argument("--debug", action="store_true", help="show full tracebacks (also: JAXDEM_DEBUG=1)")
    ap.add_argument("--version", action="version", version=f"jaxdem {jaxdem.__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", formatter_class=ShowDefaults,
                        help="run a case file")
    r.add_argument("case", help="the case file (TOML; `jaxdem keys` lists its sections and keys)")
    r.add_argument("--out", required=True, help="run directory (run.h5, summary.json, figures, checkpoint.h5)")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a case key")
    r.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.h5 (same case; a longer "
                   "run.duration is the one change allowed)")
    r.add_argument("--force", action="store_true", help="replace a run already in OUT (its files are removed first)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar (as [run] progress = false)")
    r.add_argument("--no-figures", action="store_true", help="draw no figures and write no run.xdmf (`jaxdem plot "
                   "OUT` draws them later)")
    r.add_argument("--devices", type=int, default=None, metavar="N",
                   help="cut the column into N z-slabs, one per device (default: one device; over several "
                        "processes: every device of every process)")
    _process_flags(r, "run")
    i = sub.add_parser("info", formatter_class=ShowDefaults,
                        help="print derived quantities of a case")
    i.add_argument("case", help="the case file (TOML)")
    i.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a case key")
    i.add_argument("--json", action="store_true", help="print them as JSON")
    d = sub.add_parser("demo", formatter_class=ShowDefaults,
                        help="run the embedded default job (a mini stream-insertion pour of cohesive cubes)")
    d.add_argument("--out", default="demo_output", help="run directory; an earlier demo run there is replaced")
    p = sub.add_parser("plot", formatter_class=ShowDefaults,
                        help="remake the figures (and run.xdmf) of a run directory")
    p.add_argument("run_dir", help="a run directory (its run.h5)")
    a = sub.add_parser("analyze", formatter_class=ShowDefaults,
                        help="bed, profile, coordination and clusters of a saved run -> analysis.json")
    a.add_argument("run_dir", help="a run directory (its run.h5)")
    w = sub.add_parser("sweep", formatter_class=ShowDefaults,
                        help="run a case for several values of some keys (vmapped where shapes agree)")
    w.add_argument("case", help="the base case file (TOML)")
    w.add_argument("--vary", action="append", default=[], metavar="SECTION.KEY=V1,V2,...",
                   help="a key and its values (repeat for a product; default: the case's [sweep] vary)")
    w.add_argument("--zip", action="store_true", default=None, help="pair the --vary lists instead of a product")
    w.add_argument("--out", required=True, help="sweep directory: one run directory per member, sweep.json/png")
    w.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a base-case key")
    w.add_argument("--no-batch", action="store_true", help="run members one by one instead of as vmapped ensembles")
    w.add_argument("--no-figures", action="store_true", help="draw no figures (the members' nor sweep.png; "
                   "`jaxdem plot` draws a member's later)")
    w.add_argument("--devices", type=int, default=None, metavar="N",
                   help="spread each batch's members over N local devices (default: all; members padded to a "
                        "multiple of N)")
    w.add_argument("--resume", action="store_true", help="continue a sweep in OUT: finished batches are kept, "
                   "started ones continue from their checkpoints (a longer run.duration is allowed)")
    w.add_argument("--force", action="store_true", help="replace a sweep (or runs) already in OUT")
    _process_flags(w, "sweep")
    sub.add_parser("keys", formatter_class=ShowDefaults, help="print the case-file reference")
    e = sub.add_parser("examples", formatter_class=ShowDefaults,
                        help="copy the example case files, notebooks and saved mini results into a "
                       "folder (or --list the example cases, which run, info and sweep also take by name)")
    e.add_argument("dir", nargs="?", help="a new folder for cases/, notebooks/ and docs/mini_results/")
    e.add_argument("--list", action="store_true", help="print the example cases by name")
    return ap


def _process_flags(parser, what):
    parser.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                        help=f"several processes share the {what} (jax.distributed): the address of process 0 "
                             "(or JAXDEM_COORDINATOR)")
    parser.add_argument("--num-processes", type=int, default=None, metavar="P",
                        help=f"how many processes share the {what} (or JAXDEM_NUM_PROCESSES)")
    parser.add_argument("--process-id", type=int, default=None, metavar="K",
                        help="this process's index, 0 to P - 1 (or JAXDEM_PROCESS_ID); process 0 writes the "
                             "outputs")


def _run_over_processes(args, case, group):
    """`jaxdem run` shared by several processes: one slab per device of every process, process 0
    prepares the run directory and writes every file, the others run the same loop and write nothing."""
    import jax
    from jaxdem.host.driver import run_batch
    from jaxdem.host.processes import barrier
    from jaxdem.host.run_dir import prepare_run_dir
    from jaxdem.host.runner import run_case
    from jaxdem.host.run_dir import writing
    _check_devices(args.devices, group.count)
    n = args.devices or jax.device_count()
    with writing(args.out, must_exist=args.resume) if group.leader else contextlib.nullcontext():
        if group.leader:
            prepare_run_dir(args.out, resume=args.resume, force=args.force)
        barrier("jaxdem run: directory prepared", group)
        if group.leader:
            return run_case(case, args.out, resume=args.resume, progress=False if args.no_progress else None,
                            devices=n, make_figures=not args.no_figures)
        run_batch([case], [args.out], resume=args.resume, progress=False, devices=n, writes=False)
    return None


def _demo_out_ok(out):
    """`jaxdem demo` may replace an earlier demo run in ``out``, never another run."""
    from jaxdem.host.config import ConfigError, stored_case
    from jaxdem.host.io import RunFileError, checkpoint_info
    from jaxdem.host.run_dir import RunDirectoryError, holds_run
    found = holds_run(out)
    if not found:
        return
    name = None
    try:
        if "checkpoint.h5" in found:
            name = stored_case(str(checkpoint_info(os.path.join(out, "checkpoint.h5"))[1]["case"]))["run"]["name"]
        elif "run.h5" in found:
            from jaxdem.host.io import load_run
            name = load_run(out).case["run"]["name"]
    except (RunFileError, ConfigError, KeyError):
        name = None
    if name != DEMO_NAME:
        raise RunDirectoryError(f"--out {out!r} already holds a run that is not the demo's ({', '.join(found)}): "
                                "choose another --out for the demo")


def _case_file(name):
    """A case argument as a file: the path given, or the example case of that name (``jaxdem examples --list``)."""
    if os.path.exists(name):
        return name
    from jaxdem.host.examples import bundled_case
    return bundled_case(name) or name  # not found either way: load_case says it cannot read the file


def _command(args):
    from jaxdem.host.config import load_case, reference_markdown
    if getattr(args, "case", None):
        args.case = _case_file(args.case)
    if args.cmd == "examples":
        from jaxdem.host.examples import case_names, copy_examples
        if args.list or not args.dir:
            print("\n".join(case_names()))
            return 0
        for folder in copy_examples(args.dir):
            print(f"copied: {folder}")
        return 0
    if args.cmd == "keys":
        print(reference_markdown())
        return 0
    if args.cmd in ("plot", "analyze"):
        from jaxdem.host.run_dir import writing
        with writing(args.run_dir) if os.path.isdir(args.run_dir) else contextlib.nullcontext():  # writes there
            if args.cmd == "plot":
                from jaxdem.host.report import run_figures
                for path in run_figures(args.run_dir):
                    print(path)
                return 0
            from jaxdem.host.report import analyze_run
            res = analyze_run(args.run_dir)
        print(json.dumps(strict_json({k: v for k, v in res.items() if not isinstance(v, list)}), indent=2,
                         allow_nan=False))
        print(f"written: {os.path.join(args.run_dir, 'analysis.json')}")
        return 0
    if args.cmd == "sweep":
        from jaxdem.host.processes import initialize
        from jaxdem.host.sweep import run_sweep
        group = initialize(args.coordinator, args.num_processes, args.process_id)  # flags checked first
        _check_devices(args.devices)
        interrupts.stop_if_requested()  # pressed during start-up: nothing has been written
        recs = run_sweep(args.case, args.vary, args.out, args.set, batch=not args.no_batch, progress=True,
                         zip_lists=args.zip, force=args.force, resume=args.resume, devices=args.devices,
                         processes=group, make_figures=not args.no_figures)
        for r in recs:
            s_ = r["summary"]
            print(f"{r['member']:<40} bed phi {s_.get('bed_packing_fraction_robust', float('nan')):.4f} robust, "
                  f"{s_['bed_packing_fraction']:.4f} paper's  coordination {s_['bed_mean_coordination']:.3f}  "
                  f"(batch of {r['ensemble_size']})")
        if group.leader:
            print(f"written: {os.path.join(args.out, 'sweep.json')}")
        return 0
    if args.cmd == "info":
        from jaxdem.host.estimates import derived_quantities, info_warnings
        case = load_case(args.case, args.set)
        q = derived_quantities(case)
        if args.json:
            print(json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in q.items()},
                             indent=2, allow_nan=False))  # standard JSON: an overflowed quantity is null
        else:
            width = max(len(k) for k in q)
            for k, v in q.items():
                print(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
        for w in info_warnings(case):
            print(f"warning: {w}", file=sys.stderr)
        return 0
    from jaxdem.host.runner import run_case
    if args.cmd == "demo":
        from jaxdem.host.run_dir import writing
        case = load_case(_demo_case_path())
        with writing(args.out):
            _demo_out_ok(args.out)
            return _print_run(args.out, run_case(case, args.out, force=True))
    from jaxdem.host.processes import initialize
    group = initialize(args.coordinator, args.num_processes, args.process_id)  # flags checked first
    case = load_case(args.case, args.set)
    prog = False if args.no_progress else None
    interrupts.stop_if_requested()  # pressed during start-up: nothing has been written
    if group.count > 1:
        summary = _run_over_processes(args, case, group)
        if summary is None:
            return 0
        return _print_run(args.out, summary)
    _check_devices(args.devices)
    summary = run_case(case, args.out, resume=args.resume, progress=prog, force=args.force, devices=args.devices,
                       make_figures=not args.no_figures)
    return _print_run(args.out, summary)


def _print_run(out, summary):
    print(f"results: {os.path.join(out, 'run.h5')}  summary: {os.path.join(out, 'summary.json')}")
    for f in summary.get("figures", []):
        print(f"figure:  {f}")
    keys = ("particles", "time_s", "bed_height_robust_m", "bed_packing_fraction_robust", "bed_height_m",
            "bed_packing_fraction", "contacts_per_particle", "particle_steps_per_s", "wall_time_s")
    print(json.dumps(strict_json({k: summary[k] for k in keys}), indent=2, allow_nan=False))  # undefined: null
    return 0


def _check_devices(n, processes=1):
    """ConfigError unless --devices N names 1 to the number of devices (this process's local ones, or
    with several processes every process's together); checked before any work."""
    if n is None:
        return
    import jax
    from jaxdem.host.config import ConfigError
    pool = jax.local_devices() if processes == 1 else jax.devices()
    where = "this process has" if processes == 1 else f"the {processes} processes have"
    if not 1 <= n <= len(pool):
        raise ConfigError(f"--devices {n} is not allowed: {where} {len(pool)} {'local ' * (processes == 1)}"
                          f"device(s) ({pool[0].platform}); give 1 to {len(pool)}")


def _resume_hint(args):
    if args.cmd in ("run", "sweep"):
        import shlex
        extra = "".join(f" --set {shlex.quote(s)}" for s in args.set)
        if args.cmd == "run" and args.devices:
            extra += f" --devices {args.devices}"
        if args.cmd == "sweep":
            extra += "".join(f" --vary {shlex.quote(v)}" for v in args.vary) + (" --zip" if args.zip else "")
            extra += " --no-batch" if args.no_batch else ""
            extra += f" --devices {args.devices}" if args.devices else ""
        if args.coordinator:
            extra += (f" --coordinator {args.coordinator} --num-processes {args.num_processes}"
                      f" --process-id {args.process_id}")
        return f"continue with: jaxdem {args.cmd} {shlex.quote(args.case)} --out {shlex.quote(args.out)}{extra} --resume"
    return "the demo starts afresh when run again"


def _failure_hint(args, exc):
    """What to do after a run blew up or could not insert (the failure checkpoint holds its last good state)."""
    if args.cmd not in ("run", "sweep"):
        return ""
    where = f" (its last good state is in {exc.checkpoint})" if getattr(exc, "checkpoint", None) else ""
    return (f". To start again: the same command with --force, after changing the case (e.g. a smaller "
            f"run.dt_fraction, a lower insertion speed or mass flow rate){where}; a --resume from the last regular "
            "checkpoint would meet the same failure")


def main(argv=None):
    """Run the `jaxdem` command line with ``argv`` (default: sys.argv); returns the exit status (0 ok,
    2 bad input, 3 a run stopped; the message names the key or the file)."""
    args = parser().parse_args(argv)
    debug = args.debug or os.environ.get("JAXDEM_DEBUG", "") not in ("", "0")
    with interrupts.deferred() if args.cmd in ("run", "sweep", "demo") else contextlib.nullcontext():
        return _main(args, debug)


def _main(args, debug):
    try:
        from jaxdem.host.compilation import use_persistent_cache
        use_persistent_cache()  # before anything compiles: a second identical run loads its compiled step
        from jaxdem.host.config import ConfigError
        from jaxdem.host.insertion import InsertionError
        from jaxdem.host.io import RunFileError
        from jaxdem.host.run_dir import RunDirectoryError
        from jaxdem.host.driver import RunInterrupted
        from jaxdem.device.engine import SimulationFailure
        from jaxdem.device.compiler import emitters
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"interrupted: jaxdem {args.cmd} stopped while starting; nothing was written", file=sys.stderr)
        return 130
    answers = (  # (what was raised, exit code, the one line said); the first that matches answers
        ((ConfigError, RunDirectoryError, RunFileError, FileNotFoundError, FileExistsError, PermissionError), 2,
         lambda e: f"error: {e}"),
        ((SimulationFailure, InsertionError), 3, lambda e: f"error: {e}{_failure_hint(args, e)}"),
        ((RunInterrupted,), 130, lambda e: f"{e}; {_resume_hint(args)}"),
        ((KeyboardInterrupt,), 130, lambda e: f"interrupted: jaxdem {args.cmd} stopped before it had a state to "
                                              "checkpoint"),
        ((OSError,), 2, lambda e: f"error: {_os_error_text(e)}"),
        ((Exception,), 1, lambda e: f"error: internal error ({type(e).__name__}: {e}); rerun with --debug for the "
                                    "traceback and report it"),  # a bug: one line, the traceback behind --debug
    )
    try:
        emitters()  # JAXDEM_XLA_EMITTERS checked before anything is read or compiled
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        return _command(args)
    except BrokenPipeError:  # the output went to a reader that stopped (`| head`): nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except BaseException as exc:
        for kinds, code, line in answers:
            if isinstance(exc, kinds):
                if debug:
                    raise
                print(line(exc), file=sys.stderr)
                return code
        raise


def _os_error_text(exc):
    """One line for an operating-system error the commands did not foresee (a full disk, a read-only file)."""
    from jaxdem.host.io import no_space, no_space_error
    name = exc.filename or "a file"
    if no_space(exc):
        return str(no_space_error(str(exc.filename) if exc.filename else os.getcwd()))
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return f"{name} cannot be written: {exc.strerror} (read-only file system or no permission)"
    return f"{name}: {exc.strerror or exc}"


if __name__ == "__main__":
    sys.exit(main())
