"""The envelope -> body-frame mapping (pipeline.geometry.body_frame), one for the simulation and the
report: both place an envelope file the same way, also one without ``reference``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import save_json
from pipeline.config import to_dict
from pipeline.errors import DataError
from pipeline.geometry import Capsule, Superquadric
from pipeline.geometry.body_frame import envelope_in_body_frame
from pipeline.report.obstacle import box_geometry
from pipeline.sim.config import DodgeConfig
from pipeline.sim.envelope import box_envelope


def _centred_box_doc(with_reference: bool) -> dict:
    """A superquadric fitted about the box centre, yawed in the cloud frame, axes in another order."""
    sq = Superquadric(half_axes=(0.2, 0.07, 0.12), powers=(4, 2, 2), position=(0.5, -0.3, 0.115),
                      orientation=(0.9238795, 0.0, 0.0, 0.3826834))  # fmt: skip
    doc = {"schema": "envelope/1", **sq.to_json(), "frame": "cloud"}
    if with_reference:
        doc["reference"] = "centre"
    return doc


@pytest.mark.parametrize("anchor", ["base", "as-fitted"])
@pytest.mark.parametrize("with_reference", [True, False])
def test_report_places_the_envelope_where_the_simulation_does(tmp_path: Path, anchor, with_reference):
    cfg = DodgeConfig()
    cfg_dict = to_dict(cfg)
    cfg_dict["avoidance"]["anchor"] = anchor
    cfg_dict["avoidance"]["max_power"] = 0
    from pipeline.config import from_dict

    dc = from_dict(DodgeConfig, cfg_dict, where="test")
    doc = _centred_box_doc(with_reference)
    path = tmp_path / "shape.json"
    save_json(path, doc)
    sim = box_envelope(doc, dc)
    page = box_geometry({"config": cfg_dict, "shape": str(path)})  # no mapper: the report on its own
    np.testing.assert_allclose(page.offset, sim.offset)
    assert page.shape.half_axes == sim.half_axes
    assert tuple(float(p) for p in page.shape.powers) == sim.powers
    # a centre-referenced envelope (given or by default) sits at the centre unless re-anchored
    want_z = -cfg.box.size[2] / 2 if anchor == "base" else 0.0
    assert sim.offset[2] == pytest.approx(want_z)
    # axes matched to the box: the vertical one is z, the shorter horizontal one x
    assert sim.half_axes[0] == pytest.approx(0.07) and sim.half_axes[1] == pytest.approx(0.2)


def test_capsule_in_the_report_is_the_simulation_s_pole(tmp_path: Path):
    cap = Capsule(0.03, 0.15, position=(0.5, -0.3, 0.03), orientation=(0.96, 0.0, 0.0, 0.28))
    path = tmp_path / "caps.json"
    save_json(path, {"schema": "envelope/1", **cap.to_json(), "reference": "centre"})
    cfg = to_dict(DodgeConfig())
    g = box_geometry({"config": cfg, "shape": str(path)}, mapper=lambda *a: pytest.fail("not for a capsule"))
    env = box_envelope({**cap.to_json()}, DodgeConfig())
    assert isinstance(g.shape, Capsule) and g.shape.radius == 0.03 and g.shape.half_length == 0.15
    np.testing.assert_allclose(g.half, np.asarray(env.size) / 2)
    np.testing.assert_allclose(g.shape.rotation[:, 2], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(g.offset, env.offset)
    # the page's envelope surface (body-frame directions) reaches h + r along the body's y, r across
    ends = g.shape.boundary_radius(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(ends, [0.18, 0.03, 0.03], rtol=1e-9)


def test_mapping_refuses_bad_input():
    with pytest.raises(DataError, match="unknown reference"):
        envelope_in_body_frame({"half_axes": [0.1, 0.1, 0.1], "powers": [2, 2, 2], "reference": "top"})
    with pytest.raises(DataError, match="3D"):
        envelope_in_body_frame({"half_axes": [0.1, 0.1], "powers": [2, 2]})
    with pytest.raises(DataError, match="anchor"):
        envelope_in_body_frame({"half_axes": [0.1, 0.1, 0.1], "powers": [2, 2, 2]}, anchor="up")
