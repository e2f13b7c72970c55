"""pvbatch script used by tests/test_output_files.py: what ParaView reads of a run and how it draws it.

    pvbatch tests/paraview_check.py RUN_DIR

Prints one JSON line: the reader ParaView picks for run.xdmf and the points and
cells it reads at every time, and the bounds of the glyph that
tools/paraview_cubes.py builds for one particle of half-axes (3, 2, 1) um turned
by the quaternion (0.5, 0.5, 0.5, 0.5) (body x -> lab y, y -> z, z -> x).
"""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tools"))
import paraview_cubes  # noqa: E402
from paraview.simple import (OpenDataFile, ProgrammableFilter, ProgrammableSource, Superquadric,  # noqa: E402
                             TensorGlyph, Transform, XDMFReader)

run_dir = sys.argv[1]
path = os.path.join(run_dir, "run.xdmf")
reader = OpenDataFile(path)
steps = []
for t in reader.TimestepValues:
    reader.UpdatePipeline(t)
    info = reader.GetDataInformation()
    steps.append([t, info.GetNumberOfPoints(), info.GetNumberOfCells()])
legacy = XDMFReader(FileNames=[path])
legacy.UpdatePipeline(legacy.TimestepValues[-1])
one = ProgrammableSource(OutputDataSetType="vtkPolyData", Script="""
import numpy as np
from vtkmodules.numpy_interface import dataset_adapter as dsa
from vtkmodules.vtkCommonCore import vtkPoints
out = self.GetOutput()
pts = vtkPoints()
pts.InsertNextPoint(0.0, 0.0, 0.0)
out.SetPoints(pts)
d = dsa.WrapDataObject(out)
d.PointData.append(np.array([[0.5, 0.5, 0.5, 0.5]]), "orientation")
d.PointData.append(np.array([[3e-6, 2e-6, 1e-6, 8.0, 8.0]]), "shape")
""")
axes = ProgrammableFilter(Input=one, Script=paraview_cubes.BODY_AXES)
body = Transform(Input=Superquadric(Toroidal=0, Size=1.0, PhiRoundness=0.25, ThetaRoundness=0.25))
body.Transform.Rotate = [90.0, 0.0, 0.0]
glyph = TensorGlyph(Input=axes, GlyphType=body, Tensors=["POINTS", "body_axes"], ExtractEigenvalues=0, Symmetric=0,
                    ThreeGlyphs=0, LimitScalingByEigenvalues=0)
glyph.ScaleFactor = 1.0
glyph.UpdatePipeline()
print(json.dumps({"reader": type(reader).__name__, "steps": steps,
                  "legacy": [legacy.GetDataInformation().GetNumberOfPoints(),
                             legacy.GetDataInformation().GetNumberOfCells()],
                  "glyph_bounds_um": list(glyph.GetDataInformation().GetBounds())}))
