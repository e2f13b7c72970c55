"""Render a jaxdem run in ParaView: each particle drawn as its own superquadric, saved as a PNG.

    pvbatch tools/paraview_cubes.py RUN_DIR [--out FILE.png] [--step K] [--size W H]

Opens RUN_DIR/run.xdmf with ParaView's default reader for .xdmf (Xdmf3ReaderS),
keeps the inserted particles (Threshold on ``active`` >= 0.5), and draws every
particle as a superquadric glyph: the VTK superquadric of half-size 1 with
roundness 2/n1 along its symmetry axis (turned onto body z) and 2/n2 in x-y,
transformed per particle by M = R diag(a, b, c), R the rotation of its
``orientation`` quaternion (w, x, y, z, body -> lab) and (a, b, c) its half-axes
from the ``shape`` array (ParaView's Tensor Glyph with the eigenvalue extraction
off uses M's columns as the glyph's axes). Spheres are stored as (r, r, r, 2, 2)
and come out as spheres. The roundness is that of the first inserted particle
(a case has one particle shape). Lengths are shown in micrometres (ParaView's
glyph and camera code loses the micrometre-sized glyphs of a metre-scaled scene).
Colour: height z, on a range set by the bed (0 to the bed's height from
RUN_DIR/summary.json, so that particles still falling do not stretch it; those
above it take the top colour), with a colour bar; the box (summary.json's
``box_m``) drawn as an outline up to the bed's top, or the whole column without
a bed; the snapshot's time as a label. Camera: looking along +y at the column. Writes
RUN_DIR/paraview.png unless --out is given and prints the path and the number of
particles drawn. Run it with pvbatch (or pvpython); on a machine without a
display, under xvfb-run.
"""
import argparse
import json
import os
import sys

from paraview import servermanager
from paraview.simple import (Box, ColorBy, CreateView, Delete, GetColorTransferFunction, GetScalarBar, OpenDataFile,
                             ProgrammableFilter, Render, SaveScreenshot, Show, Superquadric, TensorGlyph, Text,
                             Threshold, Transform, UpdatePipeline)

MICROMETRE = 1e6

# per particle: M = R(q) diag(a, b, c) [um] as a 9-component tensor, column after column (VTK's order)
BODY_AXES = """
import numpy as np
from vtkmodules.numpy_interface import dataset_adapter as dsa
out = self.GetOutput()
out.ShallowCopy(self.GetInput())
data = dsa.WrapDataObject(out)
q = np.asarray(data.PointData["orientation"], dtype=float).reshape(-1, 4)
q = q / np.linalg.norm(q, axis=1, keepdims=True)
w, x, y, z = q.T
R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
              np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
              np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)
half = np.asarray(data.PointData["shape"], dtype=float).reshape(-1, 5)[:, :3] * %r
M = R * half[:, None, :]
data.PointData.append(np.ascontiguousarray(M.transpose(0, 2, 1).reshape(-1, 9)), "body_axes")
data.PointData.append(np.ascontiguousarray(np.asarray(data.Points)[:, 2]), "height_um")
""" % MICROMETRE


def _summary(run_dir):
    """The run's summary.json ({} if it has none: a run still going)."""
    try:
        with open(os.path.join(run_dir, "summary.json")) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="paraview_cubes.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--out", default=None, help="PNG to write (default RUN_DIR/paraview.png)")
    ap.add_argument("--step", type=int, default=-1, help="snapshot index (default: the last)")
    ap.add_argument("--size", type=int, nargs=2, default=(900, 1200), metavar=("W", "H"))
    args = ap.parse_args(argv)
    path = os.path.join(args.run_dir, "run.xdmf")
    if not os.path.isfile(path):
        print(f"error: no run.xdmf in {args.run_dir!r} (make it with: jaxdem plot {args.run_dir})", file=sys.stderr)
        return 2
    reader = OpenDataFile(path)
    times = list(reader.TimestepValues) or [0.0]
    t = times[args.step]
    inserted = Threshold(Input=reader, Scalars=["POINTS", "active"], LowerThreshold=0.5, UpperThreshold=1.5,
                         ThresholdMethod="Between")
    in_um = Transform(Input=inserted)
    in_um.Transform.Scale = [MICROMETRE] * 3
    axes = ProgrammableFilter(Input=in_um, Script=BODY_AXES)
    UpdatePipeline(time=t, proxy=axes)
    data = servermanager.Fetch(axes)
    n = data.GetNumberOfPoints()
    if n == 0:
        print(f"error: no inserted particle at t = {t:g} s in {path}", file=sys.stderr)
        return 1
    shape = data.GetPointData().GetArray("shape")
    n1, n2 = shape.GetComponent(0, 3), shape.GetComponent(0, 4)
    source = Superquadric(Toroidal=0, Size=1.0, PhiRoundness=2.0 / n1, ThetaRoundness=2.0 / n2,
                          PhiResolution=32, ThetaResolution=32)
    body = Transform(Input=source)  # VTK's symmetry axis is y; the superquadric's n1 axis is body z
    body.Transform.Rotate = [90.0, 0.0, 0.0]
    glyphs = TensorGlyph(Input=axes, GlyphType=body, Tensors=["POINTS", "body_axes"], ExtractEigenvalues=0,
                         Symmetric=0, ThreeGlyphs=0, ColorGlyphs=1, Scalars=["POINTS", "height_um"],
                         LimitScalingByEigenvalues=0)
    glyphs.ScaleFactor = 1.0  # after construction: ParaView sets a default from the data bounds on creation
    UpdatePipeline(time=t, proxy=glyphs)
    view = CreateView("RenderView")
    view.ViewSize = list(args.size)
    view.ViewTime = t
    view.OrientationAxesVisibility = 0
    view.Background = [1.0, 1.0, 1.0]
    try:  # ParaView >= 5.10: the background is drawn only when asked for
        view.UseColorPaletteForBackground = 0
    except AttributeError:
        pass
    shown = Show(glyphs, view)
    ColorBy(shown, ("POINTS", "height_um"))  # each glyph carries its centre's height
    lut = GetColorTransferFunction("height_um")
    lut.ApplyPreset("Viridis (matplotlib)", True)
    summary = _summary(args.run_dir)
    bed_top = summary.get("bed_height_m") or 0.0  # the paper's bed height: its highest particle linked to the floor
    b = glyphs.GetDataInformation().GetBounds()
    if bed_top > 0:  # the colours span the bed, not the particles still falling above it
        lut.AutomaticRescaleRangeMode = "Never"
        lut.RescaleTransferFunction(0.0, bed_top * MICROMETRE)
    shown.SetScalarBarVisibility(view, True)
    bar = GetScalarBar(lut, view)
    bar.Title = "height [um]"
    bar.ComponentTitle = ""
    bar.TitleColor = bar.LabelColor = [0.0, 0.0, 0.0]
    if "box_m" in summary:  # the periodic box in x and y, up to the bed's top (the column without a bed)
        lx, ly, lz = summary["box_m"]
        top = min(lz, 1.2 * bed_top) if bed_top > 0 else lz
        box = Box(XLength=lx * MICROMETRE, YLength=ly * MICROMETRE, ZLength=top * MICROMETRE,
                  Center=[0.5 * lx * MICROMETRE, 0.5 * ly * MICROMETRE, 0.5 * top * MICROMETRE])
        outline = Show(box, view)
        outline.SetRepresentationType("Outline")
        outline.AmbientColor = outline.DiffuseColor = [0.3, 0.3, 0.3]
        b = (0.0, lx * MICROMETRE, 0.0, ly * MICROMETRE, 0.0, top * MICROMETRE)
    label = Text(Text=f"t = {t * 1e3:.3f} ms, {n} particles")
    label_shown = Show(label, view)
    try:
        label_shown.WindowLocation = "Upper Left Corner"  # ParaView >= 5.11
    except ValueError:
        label_shown.WindowLocation = "UpperLeftCorner"
    label_shown.Color = [0.0, 0.0, 0.0]
    label_shown.FontSize = 14
    cam = view.GetActiveCamera()
    focal = (0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3]), 0.5 * (b[4] + b[5]))
    cam.SetFocalPoint(*focal)
    extent = b[1] - b[0] if b[1] - b[0] > b[5] - b[4] else b[5] - b[4]
    cam.SetPosition(focal[0], focal[1] - 4.0 * extent, focal[2])
    cam.SetViewUp(0.0, 0.0, 1.0)
    view.ResetCamera(False)
    Render(view)
    out = args.out or os.path.join(args.run_dir, "paraview.png")
    SaveScreenshot(out, view, ImageResolution=list(args.size))
    print(f"{out}  ({n} particles at t = {t:g} s)")
    Delete(shown)
    Delete(view)  # before the interpreter exits: Xvfb's GLX context does not survive ParaView's teardown
    return 0


if __name__ == "__main__":
    sys.exit(main())
