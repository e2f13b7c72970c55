"""Strict JSON for the result files (summary.json, analysis.json, sweep.json, the calibration reports): an
undefined number is written as null, never as a bare NaN (which is not JSON). No JAX here: the CLIs import it
before they need JAX."""
from __future__ import annotations

import json
import math

import numpy as np


def strict_json(obj):
    """``obj`` as strict JSON can hold it: a float that is not finite (an undefined value: NaN, inf) becomes
    None (null), numpy scalars and arrays Python numbers and lists, tuples lists. Readers get NaN back where
    they take the values as floats (``np.asarray(values, float)`` reads null as NaN)."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path, obj, indent=1, sort_keys=False):
    """``obj`` as strict JSON (``strict_json``: null for an undefined value) in ``path``."""
    with open(path, "w") as fh:
        json.dump(strict_json(obj), fh, indent=indent, sort_keys=sort_keys, allow_nan=False)
    return path


def nan_for_null(obj):
    """A result file's values as the code computes with them: null (an undefined number) read back as NaN."""
    if isinstance(obj, dict):
        return {k: nan_for_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [nan_for_null(v) for v in obj]
    return math.nan if obj is None else obj


def read_json(path):
    """A result file written by ``write_json`` (or ``write_summary``), null read back as NaN (``nan_for_null``)."""
    with open(path) as fh:
        return nan_for_null(json.load(fh))
