"""The cell's over-the-shoulder camera: TinyRenderer images and depth, the camera
calibration, and the render cache (the last image again while nothing drawn has moved,
the parked arm left out once that is seen to change no pixel, and without shadows the
scenery drawn once: each image draws what moves and lays it over that by depth)."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterable, Iterator, Mapping

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from handeye.robot import Calibration
from handeye.sim.config import CameraConfig
from handeye.sim.physics import Physics
from handeye.sim.variation import RobotVariation
from handeye.sim.world import BinGeometry

# TinyRenderer's lighting besides the per-robot light (direction, colour, ambient)
LIGHT_DIFFUSE, LIGHT_SPECULAR = 0.6, 0.1

Image = tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32]]


class Camera:
    """A robot's camera (its variation's pose, field of view and lights, aimed at the
    bin) in the cell's client, and the cache of its last image.

    ``arm``: the arm's body, whose parked links the camera may leave out; ``scenery``:
    the bodies that never move (the tray, the table, the ground)."""

    def __init__(
        self,
        physics: Physics,
        config: CameraConfig,
        variation: RobotVariation,
        bin: BinGeometry,
        arm: int,
        scenery: Iterable[int],
    ) -> None:
        self._physics = physics
        self._client = physics.client
        self.config = config
        self.variation = variation
        self._bin = bin
        self._arm = arm
        self.scenery = tuple(scenery)
        #: body -> its visual shapes' (link, colour): the arm's and the scenery's never
        #: change, so they are read once
        self._colors = {b: self._visual_colors(b) for b in (arm, *self.scenery)}
        #: whether renders leave the parked arm out: decided on the first parked image
        self.hide_parked_arm: bool | None = None
        self._last_image: tuple[object, NDArray[np.uint8], NDArray[np.float32]] | None = None
        #: the scenery alone (RGB, z-buffer), drawn once, under every unshadowed image
        self._background: tuple[NDArray[np.uint8], NDArray[np.float32]] | None = None

    def view_matrix(self) -> list[float]:
        v = self.variation
        cx, cy = self._bin.center
        target = (
            cx + v.camera_target_offset[0],
            cy + v.camera_target_offset[1],
            self._bin.floor + v.camera_target_offset[2],
        )
        return list(self._client.computeViewMatrix(v.camera_position, target, (0, 0, 1)))

    def calibration(self) -> Calibration:
        cam = self.config
        view_gl = np.array(self.view_matrix()).reshape(4, 4).T
        view_cv = np.diag([1.0, -1.0, -1.0, 1.0]) @ view_gl
        f = (cam.height / 2) / math.tan(math.radians(self.variation.fov_deg) / 2)
        k = np.array([[f, 0, cam.width / 2], [0, f, cam.height / 2], [0, 0, 1.0]])
        return Calibration(view=view_cv, intrinsics=k, width=cam.width, height=cam.height)

    def image(self, flags: int) -> Image:
        """A fresh render: RGB (H, W, 3) uint8, the z-buffer (H, W) float32 and the
        segmentation (H, W) int32 (as ``flags`` ask); seen by the probe."""
        with self._physics.probe("render", 1):
            return self._image(flags)

    def _image(self, flags: int) -> Image:
        cam, v = self.config, self.variation
        proj = self._client.computeProjectionMatrixFOV(
            v.fov_deg, cam.width / cam.height, cam.near, cam.far
        )
        _, _, rgba, zbuf, seg = self._client.getCameraImage(
            cam.width,
            cam.height,
            viewMatrix=self.view_matrix(),
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=v.light_direction,
            lightColor=v.light_color,
            lightAmbientCoeff=v.light_ambient,
            lightDiffuseCoeff=LIGHT_DIFFUSE,
            lightSpecularCoeff=LIGHT_SPECULAR,
            shadow=int(v.shadow),
            flags=flags,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[..., :3]
        z = np.asarray(zbuf, dtype=np.float32).reshape(cam.height, cam.width)
        return (
            np.ascontiguousarray(rgb),
            z,
            np.asarray(seg, dtype=np.int32).reshape(cam.height, cam.width),
        )

    def observe(
        self, objects: Mapping[str, int], parked: bool, depth: bool
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32] | None]:
        """The camera image of the scene (and depth in metres when asked): the last image
        again when nothing drawn moved since (e.g. the drop test's images of a bin its
        gripper left alone, and the next attempt's I_0). ``objects``: name -> body of
        what is in the bin; ``parked``: the arm is where move_out_of_view left it."""
        key = self.scene_key(objects, parked)
        if self._last_image is not None and self._last_image[0] == key:
            rgb, zbuf = self._last_image[1].copy(), self._last_image[2]
        else:
            rgb, zbuf = self.draw(parked)
            self._last_image = (key, rgb.copy(), zbuf)
        if not depth:
            return rgb, None
        near, far = self.config.near, self.config.far
        metres = (far * near / (far - (far - near) * zbuf)).astype(np.float32)
        return rgb, metres

    def scene_key(self, objects: Mapping[str, int], parked: bool) -> tuple[object, ...]:
        """What an image shows, exactly: every object's pose, and the arm's joints unless
        the render leaves the parked arm out (asleep, a resting object does not move at
        all, so its pose compares equal)."""
        c = self._client
        poses = tuple((n, c.getBasePositionAndOrientation(b)) for n, b in objects.items())
        if parked and self.hide_parked_arm:
            return (True, poses)
        joints = c.getJointStates(self._arm, list(range(c.getNumJoints(self._arm))))
        return (False, poses, tuple(j[0] for j in joints))

    def draw(self, parked: bool) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """A fresh RGB image and z-buffer, uncached; the parked arm left out once this
        camera's first parked image shows that doing so changes no pixel (the renderer
        draws every triangle, seen or not). Without shadows only what moves is drawn,
        over the scenery's own image where it is nearer: the same pixels, as nothing
        else falls on the scenery (``tests/test_sim.py`` compares them on every such
        robot)."""
        hide = parked and self.hide_parked_arm is not False
        hidden = [self._arm] if hide else []
        rgb, zbuf = self._moving_over_scenery(hidden)
        if hide and self.hide_parked_arm is None:
            shown, zbuf = self._moving_over_scenery([])
            self.hide_parked_arm = bool(np.array_equal(shown, rgb))
            rgb = shown
        return rgb, zbuf

    def _moving_over_scenery(
        self, hidden: list[int]
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """A render without ``hidden``; without shadows, of what moves only, laid over
        the scenery's image (drawn on the first call) where it is nearer."""
        flags = p.ER_NO_SEGMENTATION_MASK
        if self.variation.shadow:
            with self.left_out(hidden):
                rgb, zbuf, _ = self.image(flags)
            return rgb, zbuf
        if self._background is None:
            c = self._client
            moving = [c.getBodyUniqueId(k) for k in range(c.getNumBodies())]
            with self.left_out(b for b in moving if b not in self.scenery):
                self._background = self.image(flags)[:2]
        with self.left_out([*hidden, *self.scenery]):
            rgb, zbuf, _ = self.image(flags)
        back_rgb, back_z = self._background
        nearer = zbuf < back_z
        return np.where(nearer[..., None], rgb, back_rgb), np.where(nearer, zbuf, back_z)

    @contextlib.contextmanager
    def left_out(self, bodies: Iterable[int]) -> Iterator[None]:
        """Leave ``bodies`` out of the renders inside (transparent: the image pass skips
        them)."""
        c = self._client
        shapes = [
            (b, link, rgba)
            for b in bodies
            for link, rgba in (self._colors[b] if b in self._colors else self._visual_colors(b))
        ]
        for body, link, rgba in shapes:
            c.changeVisualShape(body, link, rgbaColor=(*rgba[:3], 0.0))
        try:
            yield
        finally:
            # A signal can land between the yield and the with-block, leaving this
            # generator to be closed by the garbage collector after the world is gone.
            if c.isConnected():
                for body, link, rgba in shapes:
                    c.changeVisualShape(body, link, rgbaColor=rgba)

    def _visual_colors(self, body: int) -> list[tuple[int, tuple[float, ...]]]:
        return [(d[1], d[7]) for d in self._client.getVisualShapeData(body)]

    def arm_pixels(self) -> int:
        """How many pixels of a fresh image show the moving arm. The fixed base (link -1)
        is left out: it is the same in every image."""
        _, _, seg = self.image(flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        body, link = seg & ((1 << 24) - 1), (seg >> 24) - 1
        return int(np.count_nonzero((body == self._arm) & (seg >= 0) & (link >= 0)))
