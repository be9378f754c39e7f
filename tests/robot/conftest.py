"""Shared fixtures for the sim-core and skill tests: small URDF bodies built in code."""

from __future__ import annotations

import pytest

from robot.sim.world import SimConfig, SimWorld

TABLE_TOP_Z = 0.625


def _box_geom(size, xyz=(0.0, 0.0, 0.0)) -> str:
    g = f'<geometry><box size="{size[0]} {size[1]} {size[2]}"/></geometry>'
    o = f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/>'
    return f"<visual>{o}{g}</visual><collision>{o}{g}</collision>"


def _inertial(mass: float, com=(0.0, 0.0, 0.0)) -> str:
    return (f'<inertial><origin xyz="{com[0]} {com[1]} {com[2]}"/><mass value="{mass}"/>'
            '<inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>')


def box_urdf(size=(0.04, 0.04, 0.05), mass: float = 0.1, com=(0.0, 0.0, 0.0)) -> str:
    """A single-link box; ``com`` offsets the centre of mass from the link frame."""
    return (f'<robot name="box"><link name="base">{_inertial(mass, com)}{_box_geom(size)}'
            "</link></robot>")


#: Drawer geometry: the handle bar centre sits HANDLE_STANDOFF in front of the front face.
HANDLE_STANDOFF = 0.04


def drawer_urdf() -> str:
    """A carcass with one prismatic drawer opening along the base frame's -y (0..0.25 m); a
    12 cm x 14 mm handle bar stands 4 cm off its front (as in notes/sim_pybullet.md)."""
    drawer = (_inertial(0.5) + _box_geom((0.36, 0.28, 0.16), (0, 0.15, 0))
              + _box_geom((0.12, 0.014, 0.014), (0, -HANDLE_STANDOFF, 0))
              + _box_geom((0.014, 0.04, 0.014), (0.05, -0.02, 0))
              + _box_geom((0.014, 0.04, 0.014), (-0.05, -0.02, 0)))
    return ('<robot name="drawer">'
            f'<link name="carcass">{_inertial(5.0)}{_box_geom((0.4, 0.3, 0.2), (0, 0.15, 0))}</link>'
            f'<link name="drawer">{drawer}</link>'
            '<joint name="slide" type="prismatic"><parent link="carcass"/><child link="drawer"/>'
            '<origin xyz="0 -0.005 0"/><axis xyz="0 -1 0"/>'
            '<limit lower="0" upper="0.25" effort="100" velocity="1"/><dynamics damping="5"/>'
            "</joint></robot>")


@pytest.fixture
def tiny_world():
    """A fresh world without the EGL plugin (physics-only tests)."""
    with SimWorld(SimConfig(use_egl=False)) as w:
        yield w


def add_table(world: SimWorld) -> int:
    return world.p.loadURDF("table/table.urdf", [0.5, 0.0, 0.0])
