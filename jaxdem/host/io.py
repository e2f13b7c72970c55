"""Run output: HDF5 (h5py) snapshots and time series, checkpoints, summary.json, a reader.

Layout of ``run.h5``::

    attrs: case (TOML text), jaxdem_version, dt
    /timeseries/<name>      one row per chunk: step, time, kinetic_energy, contacts,
                            wall_contacts, max_overlap_ratio, n_active, n_builds
    /snapshots/<k:012d>/    position, velocity, orientation, angular_velocity, radius,
                            bounding_radius, shape (a, b, c, n1, n2), active (attrs step, time)
    /topology/polyvertex    0 .. N-1, the vertex cells ``run.xdmf`` refers to

``checkpoint.h5`` holds the whole SimState bit for bit, so a restarted run
continues exactly as if it had not stopped.
"""
from __future__ import annotations

import dataclasses
import errno
import json
import os
import shutil

import h5py
import jax
import jax.numpy as jnp
import numpy as np

import jaxdem
from jaxdem.device.contact.geometry import NoStats
from jaxdem.device.shapes.superquadric import MidwayStats
from jaxdem.device.neighbors import NeighborList
from jaxdem.device.state import ParticleState, kinetic_energy
from jaxdem.device.step import SimState
from jaxdem.host.config import stored_case
from jaxdem.host.strict_json import read_json, strict_json, write_json  # noqa: F401  (the result files' reader, writer)

TIMESERIES = ("step", "time", "kinetic_energy", "contacts", "wall_contacts", "max_overlap_ratio", "n_active",
              "n_builds", "floor_z", "lid_z", "floor_force", "lid_force")
COUNTS = ("step", "contacts", "wall_contacts", "n_active", "n_builds")  # stored as integers (int64)
# floor_z, lid_z: the walls' heights [m]; floor_force, lid_force: the normal force of the particles on each [N]
# (+ pressing on it); NaN in the rows of files written before they were recorded
SNAPSHOT_FIELDS = ("position", "velocity", "orientation", "angular_velocity", "radius", "bounding_radius", "shape",
                   "active")
DESCRIBED = {  # name -> (unit, description): the attributes of run.h5's datasets
    "step": ("", "time step at the end of the chunk"),
    "time": ("s", "simulated time"),
    "kinetic_energy": ("J", "translational + rotational kinetic energy of the active particles"),
    "contacts": ("", "particle-particle contacts (overlapping pairs)"),
    "wall_contacts": ("", "particle-wall contacts"),
    "max_overlap_ratio": ("", "largest overlap over the volume-equivalent radius"),
    "n_active": ("", "particles inserted (active)"),
    "n_builds": ("", "neighbour-list builds since the start"),
    "floor_z": ("m", "height of the floor"), "lid_z": ("m", "height of the lid"),
    "floor_force": ("N", "normal force of the particles on the floor (+ pressing on it)"),
    "lid_force": ("N", "normal force of the particles on the lid (+ pressing on it)"),
    "position": ("m", "(N, 3) centre of mass; NaN for a slot not yet inserted (a stream's parked slots: ParaView "
                 "and meshio then show the inserted particles only)"), "velocity": ("m/s", "(N, 3) centre-of-mass velocity"),
    "orientation": ("", "(N, 4) unit quaternion (w, x, y, z), body frame to lab frame"),
    "angular_velocity": ("rad/s", "(N, 3) angular velocity, lab frame"),
    "radius": ("m", "(N,) volume-equivalent radius"), "bounding_radius": ("m", "(N,) radius of the enclosing sphere"),
    "shape": ("m, m, m, -, -", "(N, 5) superquadric half-axes a, b, c and blockiness n1, n2; spheres and clumps "
              "(r, r, r, 2, 2) with r the volume-equivalent radius"),
    "active": ("", "(N,) 1 for an inserted particle, 0 for a slot not yet inserted (parked in the factory)"),
    "species": ("", "(N,) species id: the index of the particle's [[species]] table in the case (0 without "
                "species); its material's too"),
    "polyvertex": ("", "(N,) vertex indices 0 .. N - 1: the points' topology for XDMF readers (run.xdmf)"),
}


def _describe(dataset, name):
    dataset.attrs["unit"], dataset.attrs["description"] = DESCRIBED[name]


_CLASSES = {c.__name__: c for c in (SimState, ParticleState, NeighborList, NoStats, MidwayStats)}



class RunFileError(ValueError):
    """A run.h5 or checkpoint.h5 that cannot be read as one (missing, truncated, foreign), naming the file."""


class NoSpaceError(RunFileError):
    """A file that could not be written for want of space, naming it, the space it needs and the space free."""


def _unreadable(path, exc, what):
    detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return RunFileError(f"{path} is not a readable {what} (truncated, or not written by jaxdem?): {detail}")


def no_space(exc) -> bool:
    """True for the error of a full file system (errno 28; HDF5 reports it in its message)."""
    return getattr(exc, "errno", None) == errno.ENOSPC or "errno = 28" in str(exc) or "No space left" in str(exc)


def no_space_error(path, needed=None):
    """NoSpaceError for ``path``: the space it needs (bytes, if known) and what is free there."""
    try:
        free = shutil.disk_usage(os.path.dirname(os.path.abspath(path))).free
        have = f"{free / 1e6:.3g} MB free there"
    except OSError:
        have = "the free space could not be read"
    need = f"it needs about {needed / 1e6:.3g} MB, " if needed else ""
    return NoSpaceError(f"no space left on the device for {path}: {need}{have}; free some space, then continue "
                        "(the files written before are intact)")


def _write_error(path, exc, what, needed=None):
    """The clean error of a failed write to ``path``: no space, read-only, or an unreadable file."""
    if no_space(exc):
        return no_space_error(path, needed)
    if getattr(exc, "errno", None) in (errno.EROFS, errno.EACCES, errno.EPERM) or "Read-only file system" in str(exc):
        return RunFileError(f"{path} cannot be written: read-only file system or no permission")
    return _unreadable(path, exc, what)


def state_bytes(tree) -> int:
    """Bytes of a pytree's arrays (the size of its checkpoint, before HDF5's few kB of structure)."""
    return int(sum(np.asarray(x).nbytes for x in jax.tree.leaves(tree)))


def timeseries_row(sim: SimState, dt, walls=()) -> dict:
    """One row of run.h5's time series (TIMESERIES) at the state ``sim``; walls: the domain's
    (``Domain.wall_list``), whose floor and lid heights and loads the row holds (NaN without them)."""
    p = sim.particles
    t = int(sim.step) * dt
    row = {"step": int(sim.step), "time": t, "kinetic_energy": kinetic_energy(p),
           "contacts": int(sim.contacts), "wall_contacts": int(sim.wall_contacts),
           "max_overlap_ratio": float(sim.max_overlap_ratio), "n_active": int(np.sum(np.asarray(p.active))),
           "n_builds": int(sim.neighbors.n_builds), "floor_z": np.nan, "lid_z": np.nan, "floor_force": np.nan,
           "lid_force": np.nan}
    force = np.asarray(sim.wall_force)
    for w, wall in enumerate(walls):
        if wall.name in ("floor", "lid"):
            row[f"{wall.name}_z"] = float(wall.position_at(t)[0][2])
            row[f"{wall.name}_force"] = -float(np.dot(force[w], wall.normal))
    return row


class UnwrittenRun:
    """A RunWriter that writes nothing (the processes other than 0 of a run over several processes)."""

    def __init__(self, walls=()):
        self.walls = walls

    def record(self, sim: SimState, dt):
        """The time-series row of the state (nothing is written)."""
        return timeseries_row(sim, dt, self.walls)

    def snapshot(self, sim: SimState, dt):
        """Nothing (a run without files keeps no snapshots)."""
        pass

    def store_case(self):
        """Nothing (a run without files stores no case)."""
        pass


class RunWriter:
    """Appends time series and snapshots to ``run.h5`` in a run directory.

    append=True (a resumed run) keeps what is there up to ``resume_step``: later
    time-series rows and snapshots belong to the interrupted continuation and are
    dropped; the stored case is replaced by the resumed one (it may run longer)."""

    def __init__(self, out_dir, case_toml, dt, append=False, resume_step=None, walls=(), box=None,
                 precision="double"):
        os.makedirs(out_dir, exist_ok=True)
        self.path = os.path.join(out_dir, "run.h5")
        self.case_toml, self.dt, self.walls, self.box, self.precision = case_toml, dt, walls, box, precision
        mode = "a" if append and os.path.exists(self.path) else "w"
        try:
            with h5py.File(self.path, mode) as f:
                if mode == "w":
                    self._store_case(f)
                    ts = f.create_group("timeseries")
                    ts.attrs["description"] = "one row per chunk, at its end"
                    for name in TIMESERIES:
                        _describe(ts.create_dataset(name, shape=(0,), maxshape=(None,),
                                                    dtype="i8" if name in COUNTS else "f8"), name)
                    f.create_group("snapshots")
                else:
                    ts = f["timeseries"]
                    for name in TIMESERIES:  # a file written before a series was recorded: NaN in its rows
                        if name not in ts:
                            _describe(ts.create_dataset(name, data=np.full(ts["step"].shape, np.nan), maxshape=(None,)),
                                      name)
                if mode == "a" and resume_step is not None:
                    for name in [n for n in f["snapshots"] if int(f["snapshots"][n].attrs["step"]) > resume_step]:
                        del f["snapshots"][name]
        except (OSError, KeyError, RuntimeError) as exc:
            raise _write_error(self.path, exc, "jaxdem run file") from None

    def _store_case(self, f):
        f.attrs["case"] = self.case_toml
        f.attrs["jaxdem_version"] = jaxdem.__version__
        f.attrs["dt"] = self.dt
        f.attrs["units"] = "SI (m, s, kg, N, J); each dataset's unit and description are its attributes"
        if self.box is not None:
            f.attrs["box_m"] = np.asarray(self.box, np.float64)
            f.attrs["box"] = ("lx, ly [m]: periodic lengths in x and y; lz [m]: the height between the floor and "
                              "the lid at t = 0 (z = 0 at the floor)")
        f.attrs["walls"] = "; ".join(
            f"{w.name}: point {tuple(float(x) for x in w.point)} m at t = 0, normal {tuple(w.normal)} (into the "
            f"domain), motion {w.motion.kind}, {'attracts' if w.attracts else 'contact only'}" for w in self.walls)
        f.attrs["quaternion"] = "(w, x, y, z): the rotation from the body frame to the lab frame"
        f.attrs["shape_columns"] = "a, b, c [m] (half-axes along body x, y, z), n1, n2 [-] (blockiness)"
        f.attrs["precision"] = (f"{self.precision}: every stored array float64" + (
            "; the contact laws and the superquadric midway solve were evaluated in float32"
            if self.precision == "mixed" else ""))

    def store_case(self):
        """Write the case into run.h5 (a resumed run: once its checkpoint holds it, not before)."""
        with h5py.File(self.path, "a") as f:
            self._store_case(f)

    def record(self, sim: SimState, dt):
        """Append the state's time-series row (time [s], kinetic energy [J], contacts, wall forces [N], ...) to
        run.h5 and return it."""
        row = timeseries_row(sim, dt, self.walls)
        try:
            self._append_row(row)
        except (OSError, RuntimeError) as exc:
            raise _write_error(self.path, exc, "jaxdem run file", 1e6) from None
        return row

    def _append_row(self, row):
        """The row written after the rows of earlier steps (the series' steps increase; a resumed run's rows
        past its checkpoint are dropped here, and any tail a cut-short write left): one element per series,
        whatever the length of the run."""
        with h5py.File(self.path, "a") as f:
            ts = f["timeseries"]
            rows = min(ts[name].shape[0] for name in TIMESERIES)  # equal unless a write was cut short
            n = rows
            if rows and ts["step"][rows - 1] >= row["step"]:  # a resume: the rows from this step on go
                n = int(np.searchsorted(ts["step"][:rows], row["step"], side="left"))
            for name in TIMESERIES:
                d = ts[name]
                d.resize((n + 1,))
                d[n] = row[name]

    def snapshot(self, sim: SimState, dt):
        """Append the state's particles (positions [m], velocities [m/s], orientations, ...) to run.h5."""
        try:
            self._snapshot(sim, dt)
        except (OSError, RuntimeError) as exc:
            raise _write_error(self.path, exc, "jaxdem run file", state_bytes(sim.particles)) from None

    def _snapshot(self, sim: SimState, dt):
        p = sim.particles
        with h5py.File(self.path, "a") as f:
            g = f["snapshots"]
            name = f"{int(sim.step):012d}"
            if name in g:
                del g[name]
            s = g.create_group(name)
            inserted = np.asarray(p.active, bool)
            for k in SNAPSHOT_FIELDS:
                v = np.asarray(getattr(p, k))
                v = v.astype(np.uint8) if v.dtype == bool else v  # plain integers: readable by ParaView
                if k == "position":  # a slot not yet inserted has no place in the domain: viewers skip NaN points
                    v = np.where(inserted[:, None], v, np.nan)
                _describe(s.create_dataset(k, data=v, compression="gzip", compression_opts=1), k)
            _describe(s.create_dataset("species", data=np.asarray(p.material_id, np.int32), compression="gzip",
                                       compression_opts=1), "species")
            s.attrs["step"] = int(sim.step)
            s.attrs["time"] = int(sim.step) * dt


def _save_tree(group, obj):
    group.attrs["__class__"] = type(obj).__name__
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            _save_tree(group.create_group(f.name), v)
        elif isinstance(v, (int, float)) and not hasattr(v, "shape"):
            group.attrs[f.name] = v
        else:
            group.create_dataset(f.name, data=np.asarray(v))


_FORMER_NAMES = {"pair_state": "midway"}  # field -> its name in checkpoints written before it was renamed
def _former_pair_stats(kw, group):
    """A checkpoint written when the midway counters were fields of the state: its MidwayStats (a sphere
    run's zeros; ``driver`` gives a state the statistics of its engine's family)."""
    if "newton_iterations" not in group:
        return NoStats()
    return MidwayStats(**{new: jnp.asarray(group[old][()], jnp.int64) for new, old in (
        ("iterations", "newton_iterations"), ("failures", "newton_failures"), ("solved", "newton_pairs"),
        ("near", "near_pairs"))})


# field -> its value in checkpoints written before it existed, from the fields read so far and the group
_ADDED_FIELDS = {"wall_force": lambda kw, group: jnp.zeros((kw["wall_tangential"].shape[1], 3)),
                 "pair_stats": _former_pair_stats}


def _load_tree(group):
    cls = _CLASSES[group.attrs["__class__"]]
    kw = {}
    for f in dataclasses.fields(cls):
        name = f.name if f.name in group or f.name in group.attrs else _FORMER_NAMES.get(f.name, f.name)
        if name not in group and name not in group.attrs and name in _ADDED_FIELDS:
            kw[f.name] = _ADDED_FIELDS[name](kw, group)
        elif name in group:
            item = group[name]
            kw[f.name] = _load_tree(item) if isinstance(item, h5py.Group) else jnp.asarray(item[()])
        else:
            kw[f.name] = int(group.attrs[f.name])
    return cls(**kw)


def write_checkpoint(path, sim: SimState, case_toml="", extra=None):
    """Write the whole SimState (bit for bit) and the case to ``path``: to ``path.tmp`` first, then
    renamed over ``path``, so a checkpoint is whole or absent. A write that fails (a full disk,
    Ctrl-C) leaves no temporary and the previous checkpoint as it was (``NoSpaceError`` names the
    space needed)."""
    tmp = path + ".tmp"
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["case"] = case_toml
            f.attrs["jaxdem_version"] = jaxdem.__version__
            for k, v in (extra or {}).items():
                f.attrs[k] = v
            _save_tree(f.create_group("state"), sim)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.remove(tmp)
        except OSError:
            pass
        if isinstance(exc, (OSError, RuntimeError)):
            raise _write_error(path, exc, "jaxdem checkpoint", state_bytes(sim)) from None
        raise
    return path


def _open_checkpoint(path, read):
    """read(file) on an open checkpoint; ``RunFileError`` if the file is missing or not one."""
    if not os.path.isfile(path):
        raise RunFileError(f"no checkpoint at {path}")
    try:
        with h5py.File(path, "r") as f:
            if f.get("state") is None or "case" not in f.attrs:
                raise KeyError("no /state group or case attribute")
            return read(f)
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise _unreadable(path, exc, "jaxdem checkpoint") from None


def read_checkpoint(path):
    """(SimState, attrs dict) from a checkpoint file; ``RunFileError`` if it is not one."""
    return _open_checkpoint(path, lambda f: (_load_tree(f["state"]), dict(f.attrs)))


def checkpoint_info(path):
    """(step, attrs dict) of a checkpoint without loading its state (the stored case is attrs["case"])."""
    return _open_checkpoint(path, lambda f: (int(f["state"]["step"][()]), dict(f.attrs)))


_XDMF_ATTRIBUTES = (("position", "Vector", 3), ("velocity", "Vector", 3), ("angular_velocity", "Vector", 3),
                    ("orientation", "Matrix", 4), ("shape", "Matrix", 5), ("radius", "Scalar", 1),
                    ("bounding_radius", "Scalar", 1), ("active", "Scalar", 1), ("species", "Scalar", 1))
POLYVERTEX = "topology/polyvertex"  # 0 .. N-1: one vertex cell per particle slot (written once per run.h5)


def _xdmf_number(ds):
    """(NumberType, Precision) of an HDF5 dataset for an XDMF DataItem."""
    kind = {"f": "Float", "u": "UInt", "i": "Int"}.get(ds.dtype.kind)
    if kind is None:
        raise RunFileError(f"dataset {ds.name} has dtype {ds.dtype}, which XDMF cannot describe")
    return kind, ds.dtype.itemsize


def _hdf_item(ds, dims):
    num, prec = _xdmf_number(ds)
    return (f'<DataItem Dimensions="{dims}" NumberType="{num}" Precision="{prec}" Format="HDF">'
            f'run.h5:{ds.name}</DataItem>')


def _ensure_polyvertex(path, n):
    """The connectivity dataset 0 .. n-1 in run.h5 (added to files written before it existed)."""
    with h5py.File(path, "r") as f:
        if POLYVERTEX in f and f[POLYVERTEX].shape == (n,):
            return
    with h5py.File(path, "a") as f:
        if POLYVERTEX in f:
            del f[POLYVERTEX]
        _describe(f.create_dataset(POLYVERTEX, data=np.arange(n, dtype=np.int64)), "polyvertex")


def write_xdmf(run_dir) -> str:
    """Write ``run.xdmf`` beside ``run.h5``: a temporal collection of the snapshots (XDMF 3).

    Each snapshot is a Polyvertex grid with one vertex cell per particle slot (the
    connectivity 0 .. N-1 in ``run.h5:/topology/polyvertex``), so ParaView's default
    XDMF reader (Xdmf3ReaderS), its legacy XDMFReader and meshio read it. Every slot
    is a point, inserted or not: a slot not yet inserted (stream runs) has ``active = 0``
    and a NaN position in the snapshots, so viewers skip it (``tools/paraview_cubes.py``
    also thresholds on ``active >= 0.5``).
    Point attributes: position (again, for readers that take the geometry of the first
    step only, as meshio's TimeSeriesReader), velocity, angular_velocity, orientation
    (quaternion w, x, y, z, body -> lab), shape (a, b, c, n1, n2), radius
    (volume-equivalent), bounding_radius, active (1 = inserted), species (the [[species]] index; in files
    written before it was recorded: absent). Precision follows
    each dataset's dtype."""
    h5 = os.path.join(run_dir, "run.h5")
    grids = []
    try:
        with h5py.File(h5, "r") as f:
            names = sorted(f["snapshots"])
            n = f["snapshots"][names[0]]["position"].shape[0] if names else 0
        if names:
            _ensure_polyvertex(h5, n)
        with h5py.File(h5, "r") as f:
            for name in names:
                g = f["snapshots"][name]
                items = [f'   <Grid Name="step {name}" GridType="Uniform">',
                         f'    <Time Value="{float(g.attrs["time"])!r}"/>',
                         f'    <Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1">',
                         f'     {_hdf_item(f[POLYVERTEX], n)}', '    </Topology>',
                         '    <Geometry GeometryType="XYZ">', f'     {_hdf_item(g["position"], f"{n} 3")}',
                         '    </Geometry>']
                for attr, kind, width in _XDMF_ATTRIBUTES:
                    if attr not in g:
                        continue
                    dims = f"{n}" if width == 1 else f"{n} {width}"
                    items += [f'    <Attribute Name="{attr}" AttributeType="{kind}" Center="Node">',
                              f'     {_hdf_item(g[attr], dims)}', '    </Attribute>']
                items.append("   </Grid>")
                grids.append("\n".join(items))
    except (OSError, KeyError, RuntimeError) as exc:
        raise _write_error(h5, exc, "jaxdem run file") from None
    text = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n <Domain>\n'
            '  <Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n'
            + "\n".join(grids) + "\n  </Grid>\n </Domain>\n</Xdmf>\n")
    path = os.path.join(run_dir, "run.xdmf")
    with open(path, "w") as fh:
        fh.write(text)
    return path


def write_summary(out_dir, summary: dict):
    """summary.json, written whole (a temporary renamed over it), strict JSON (``strict_json``)."""
    path = os.path.join(out_dir, "summary.json")
    try:
        with open(path + ".tmp", "w") as fh:
            json.dump(strict_json(summary), fh, indent=2, sort_keys=True, allow_nan=False)
        os.replace(path + ".tmp", path)
    except OSError as exc:
        try:
            os.remove(path + ".tmp")
        except OSError:
            pass
        raise _write_error(path, exc, "summary", 1e5) from None
    return path


@dataclasses.dataclass
class RunData:
    """A run loaded back: the case, the time series, the snapshot steps and a loader for each."""

    path: str
    case_toml: str
    dt: float
    timeseries: dict
    snapshot_names: list
    summary: dict

    def snapshot(self, k=-1) -> dict:
        """Snapshot k (default: the last) as a dict of numpy arrays plus step and time."""
        if not self.snapshot_names:
            raise RunFileError(f"{self.path} holds no snapshot (run.snapshots = 0?)")
        try:
            with h5py.File(self.path, "r") as f:
                g = f["snapshots"][self.snapshot_names[k]]
                out = {name: g[name][()] for name in g}
                out["active"] = out["active"].astype(bool)
                out["step"], out["time"] = int(g.attrs["step"]), float(g.attrs["time"])
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise _unreadable(self.path, exc, "jaxdem run file") from None
        return out

    @property
    def case(self) -> dict:
        """The validated case this run ran (defaults filled; ``config.stored_case``)."""
        return stored_case(self.case_toml, source=self.path)


def load_run(run_dir) -> RunData:
    """Read a run directory written by ``jaxdem run``; ``RunFileError`` if its run.h5 is missing or unreadable."""
    path = os.path.join(run_dir, "run.h5")
    if not os.path.isfile(path):
        raise RunFileError(f"no run.h5 in {run_dir!r}")
    try:
        with h5py.File(path, "r") as f:
            ts = {k: f["timeseries"][k][()] for k in f["timeseries"]}
            names = sorted(f["snapshots"].keys())
            case, dt = str(f.attrs["case"]), float(f.attrs["dt"])
    except (OSError, KeyError, ValueError, RuntimeError) as exc:
        raise _unreadable(path, exc, "jaxdem run file") from None
    sp = os.path.join(run_dir, "summary.json")
    try:
        summary = read_json(sp) if os.path.exists(sp) else {}
    except (OSError, ValueError) as exc:
        raise RunFileError(f"{sp} is not readable JSON: {exc}") from None
    return RunData(path=path, case_toml=case, dt=dt, timeseries=ts, snapshot_names=names, summary=summary)
