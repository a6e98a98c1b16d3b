"""Property-based tests of the mesh loader: random bytes, truncated files of every format and
random OBJ text either load as a mesh or give the one-line InputError, nothing else."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from shapespace.errors import InputError
from shapespace.meshes import MESH_SUFFIXES, load_mesh

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid_files() -> dict[str, bytes]:
    """A small valid file of every format we read."""
    m = trimesh.creation.box(extents=(1.0, 0.5, 0.8))
    out = {}
    for suffix in MESH_SUFFIXES:
        blob = m.export(file_type=suffix[1:]) if suffix != ".gltf" else \
            next(iter(m.export(file_type="gltf", embed_buffers=True).values()))
        out[suffix] = blob.encode() if isinstance(blob, str) else blob
    return out


VALID = _valid_files()


def _outcome(suffix: str, data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"fuzz{suffix}"
        p.write_bytes(data)
        try:
            m = load_mesh(p)
        except InputError as e:
            msg = str(e)
            assert msg.startswith(str(p)) and "\n" not in msg, msg
            return
        assert m.n_faces > 0 and m.vertices.shape[1] == 3 and np.isfinite(m.vertices).all()
        assert np.abs(m.vertices).max() <= 0.5 + 1e-9  # normalized into the working frame
        assert m.faces.min() >= 0 and m.faces.max() < m.n_vertices


@SETTINGS
@given(st.sampled_from(MESH_SUFFIXES), st.binary(max_size=2048))
def test_random_bytes_load_or_fail_with_one_line(suffix, data):
    _outcome(suffix, data)


@SETTINGS
@given(st.sampled_from(MESH_SUFFIXES), st.floats(0.0, 1.0))
def test_truncated_files_load_or_fail_with_one_line(suffix, frac):
    blob = VALID[suffix]
    _outcome(suffix, blob[: int(len(blob) * frac)])


@SETTINGS
@given(st.sampled_from(MESH_SUFFIXES), st.integers(0, 10_000), st.integers(0, 255))
def test_one_corrupted_byte_loads_or_fails_with_one_line(suffix, pos, value):
    blob = bytearray(VALID[suffix])
    blob[pos % len(blob)] = value
    _outcome(suffix, bytes(blob))


_number = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
                    st.integers(-10, 10).map(str), st.sampled_from(["nan", "1e308", "-1e400", "x", ""]))
_line = st.one_of(
    st.tuples(st.just("v"), _number, _number, _number).map(" ".join),
    st.lists(st.integers(-6, 8).map(str), min_size=1, max_size=5).map(lambda t: "f " + " ".join(t)),
    st.text(max_size=20).map(lambda t: "# " + t),
    st.text(max_size=30),
)


@SETTINGS
@given(st.lists(_line, max_size=30))
@example(lines=["v 0.0 0.0 ", "f 0"])  # trimesh keeps the two columns: once a ValueError traceback
def test_random_obj_text_loads_or_fails_with_one_line(lines):
    _outcome(".obj", "\n".join(lines).encode("utf-8", errors="replace"))
