"""AprilTag images and a small MuJoCo scene that films a tagged block, for testing video demos.

`tag_image` renders a tag from the family's own code table, read from the C library that
`pupil-apriltags` ships (its `<family>_create()` struct: codes, bit positions, widths), the same
way AprilTag's `apriltag_to_image` does; nothing is downloaded. `TagBlockScene` is plain MuJoCo
(no robosuite): a table, a grey block with the tag on top, an optional occluder, and a fixed
camera whose intrinsics and OpenCV-convention pose it reports, so a test can render frames,
run `silo demos record-video` on them and compare with the block's true path.

Rendering needs an OpenGL backend: set MUJOCO_GL (egl or osmesa) before importing mujoco.
"""

from __future__ import annotations

import ctypes
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

__all__ = ["BLOCK_HALF_SIZE_M", "TAG_CELLS", "TagBlockScene", "TagFamily", "tag_family", "tag_image"]

BLOCK_HALF_SIZE_M = 0.025
"""The test block is a 5 cm cube."""

TAG_CELLS = 10
"""tag36h11 is 10 cells across: a white ring, the black square (8 cells), 6x6 data bits."""


class _Family(ctypes.Structure):
    """AprilTag 3's `apriltag_family_t` (apriltag.h), up to the fields read here."""

    _fields_ = [
        ("ncodes", ctypes.c_uint32),
        ("codes", ctypes.POINTER(ctypes.c_uint64)),
        ("width_at_border", ctypes.c_int),
        ("total_width", ctypes.c_int),
        ("reversed_border", ctypes.c_bool),
        ("nbits", ctypes.c_uint32),
        ("bit_x", ctypes.POINTER(ctypes.c_uint32)),
        ("bit_y", ctypes.POINTER(ctypes.c_uint32)),
        ("h", ctypes.c_int32),
        ("name", ctypes.c_char_p),
    ]


@dataclass(frozen=True)
class TagFamily:
    """A tag family's code table: `codes` (ncodes,) uint64, data bit cells (`bit_x`, `bit_y`,
    relative to the black border's corner), and the widths in cells."""

    name: str
    codes: np.ndarray
    bit_x: np.ndarray
    bit_y: np.ndarray
    width_at_border: int
    total_width: int
    reversed_border: bool


def tag_family(name: str = "tag36h11") -> TagFamily:
    """Copy family `name`'s code table out of the libapriltag that pupil-apriltags loads."""
    from silo.demos.video import new_detector

    lib: Any = new_detector(name).libc
    create, destroy = getattr(lib, f"{name}_create"), getattr(lib, f"{name}_destroy")
    create.restype = ctypes.POINTER(_Family)
    destroy.restype = None
    ptr = create()
    try:
        f = ptr.contents
        return TagFamily(
            name=name,
            codes=np.array([f.codes[i] for i in range(f.ncodes)], dtype=np.uint64),
            bit_x=np.array([f.bit_x[i] for i in range(f.nbits)], dtype=np.int64),
            bit_y=np.array([f.bit_y[i] for i in range(f.nbits)], dtype=np.int64),
            width_at_border=int(f.width_at_border),
            total_width=int(f.total_width),
            reversed_border=bool(f.reversed_border),
        )
    finally:
        destroy(ptr)


def tag_image(tag_id: int, family: str | TagFamily = "tag36h11", pixels_per_cell: int = 1) -> np.ndarray:
    """Tag `tag_id` as a (W, W) uint8 image, W = total_width * `pixels_per_cell`, top edge first.

    Mirrors `apriltag_to_image`: black everywhere, a one-cell white ring around the black border
    (unless the family's border is reversed), and each set data bit (most significant first) white.
    """
    fam = tag_family(family) if isinstance(family, str) else family
    if not 0 <= tag_id < len(fam.codes):
        raise ValueError(f"{fam.name} has ids 0..{len(fam.codes) - 1}, got {tag_id}")
    cells = np.zeros((fam.total_width, fam.total_width), dtype=np.uint8)
    ring = fam.width_at_border + (0 if fam.reversed_border else 2)
    lo = (fam.total_width - ring) // 2
    hi = lo + ring - 1
    cells[lo, lo : hi + 1] = cells[hi, lo : hi + 1] = cells[lo : hi + 1, lo] = cells[lo : hi + 1, hi] = 255
    border = (fam.total_width - fam.width_at_border) // 2
    code, nbits = int(fam.codes[tag_id]), len(fam.bit_x)
    for i in range(nbits):
        if code >> (nbits - 1 - i) & 1:
            cells[fam.bit_y[i] + border, fam.bit_x[i] + border] = 255
    return np.kron(cells, np.ones((pixels_per_cell, pixels_per_cell), dtype=np.uint8))


def _camera_xyaxes(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera x and y axes (6,) for a camera at `pos` looking at `target`, with image right
    along world +x as far as the view allows (MuJoCo cameras look along their -z)."""
    back = (pos - target) / np.linalg.norm(pos - target)
    right = np.cross([0.0, 0.0, 1.0], back)
    right = np.array([1.0, 0.0, 0.0]) if np.linalg.norm(right) < 1e-6 else right / np.linalg.norm(right)
    right = -right if right[0] < 0 else right
    return np.concatenate([right, np.cross(back, right)])


class TagBlockScene:
    """A block (5 cm cube) with tag `tag_id` on its top face, filmed by a fixed camera.

    The tag covers the whole top face (its 10 cells span 5 cm, so the black square the detector
    measures is `tag_size_m` = 4 cm) with its top edge toward the block's +y. Its face lies
    `tag_face_above_centre_m` above the block centre, so `record-video` needs tag offset
    (0, 0, that). The block and an occluder (a dark slab) are mocap bodies, posed per frame.
    """

    def __init__(
        self,
        tag_id: int = 0,
        width: int = 320,
        height: int = 240,
        fovy_deg: float = 40.0,
        camera_pos: tuple[float, float, float] = (0.0, -0.12, 0.42),
        camera_target: tuple[float, float, float] = (0.0, 0.0, 0.05),
    ) -> None:
        import cv2
        import mujoco

        self.width, self.height, self.fovy_deg = width, height, fovy_deg
        self.tag_size_m = 2 * BLOCK_HALF_SIZE_M * 8 / TAG_CELLS
        tag_half_thick = 0.0005
        self.tag_face_above_centre_m = BLOCK_HALF_SIZE_M + tag_half_thick
        xyaxes = " ".join(f"{v:.9f}" for v in _camera_xyaxes(np.array(camera_pos), np.array(camera_target)))
        h = BLOCK_HALF_SIZE_M
        with tempfile.TemporaryDirectory() as tmp:
            texture = Path(tmp) / "tag.png"
            cv2.imwrite(str(texture), np.repeat(tag_image(tag_id, pixels_per_cell=32)[:, :, None], 3, axis=2))
            xml = f"""
<mujoco>
  <visual><headlight ambient=".7 .7 .7" diffuse=".3 .3 .3" specular="0 0 0"/><quality shadowsize="0"/></visual>
  <asset>
    <texture name="tag" type="2d" file="{texture}"/>
    <material name="tag" texture="tag" specular="0" shininess="0"/>
    <texture name="table" type="2d" builtin="checker" rgb1=".35 .3 .25" rgb2=".45 .4 .35" width="64" height="64"/>
    <material name="table" texture="table" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <geom type="plane" size=".6 .6 .01" material="table"/>
    <body name="block" mocap="true" pos="0 0 {h}">
      <geom type="box" size="{h} {h} {h}" rgba=".55 .2 .2 1"/>
      <geom type="box" pos="0 0 {h}" size="{h} {h} {tag_half_thick}" material="tag"/>
    </body>
    <body name="occluder" mocap="true" pos="0 0 -1">
      <geom type="box" size=".03 .05 .005" rgba=".1 .1 .1 1"/>
    </body>
    <camera name="cam" pos="{camera_pos[0]} {camera_pos[1]} {camera_pos[2]}" xyaxes="{xyaxes}" fovy="{fovy_deg}"/>
  </worldbody>
</mujoco>"""
            self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._mujoco = mujoco
        mujoco.mj_forward(self.model, self.data)
        self._renderer: Any = mujoco.Renderer(self.model, height, width)

    def intrinsics(self) -> tuple[float, float, float, float]:
        """fx, fy, cx, cy in pixels: square pixels, fy = (H/2) / tan(fovy/2), centre at (W/2, H/2)."""
        fy = (self.height / 2) / np.tan(np.deg2rad(self.fovy_deg) / 2)
        return (float(fy), float(fy), self.width / 2, self.height / 2)

    def camera_pose(self) -> np.ndarray:
        """T_world_camera (4, 4) of the OpenCV optical frame (MuJoCo's camera frame with y, z flipped)."""
        pose = np.eye(4)
        pose[:3, :3] = self.data.cam_xmat[0].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = self.data.cam_xpos[0]
        return pose

    def render(
        self, block_xy: tuple[float, float], yaw_rad: float = 0.0, occluder_xy: tuple[float, float] | None = None
    ) -> np.ndarray:
        """Grayscale (H, W) uint8 frame with the block resting on the table at `block_xy` (m),
        turned `yaw_rad` about z, and the occluder 2 cm above the block top at `occluder_xy`
        (None: out of sight)."""
        self.data.mocap_pos[0] = [block_xy[0], block_xy[1], BLOCK_HALF_SIZE_M]
        self.data.mocap_quat[0] = [np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)]
        if occluder_xy is None:
            self.data.mocap_pos[1] = [0.0, 0.0, -1.0]
        else:
            self.data.mocap_pos[1] = [occluder_xy[0], occluder_xy[1], 2 * BLOCK_HALF_SIZE_M + 0.02]
        self._mujoco.mj_forward(self.model, self.data)
        self._renderer.update_scene(self.data, camera="cam")
        rgb = self._renderer.render()
        gray = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        return np.clip(np.rint(gray), 0, 255).astype(np.uint8)

    def close(self) -> None:
        """Free the OpenGL context (do it before interpreter exit: EGL complains otherwise)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> TagBlockScene:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
