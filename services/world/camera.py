"""The overhead RGB-D camera: offscreen rendering on the CPU (MUJOCO_GL=egl or osmesa).

Two cameras: "phoxi" (the default), the real cell's PhoXi as services/world/phoxi.py models
it, at 1032 x 772 about 1.0 m above the table, with the robot's arms and grippers across the
bottom of the frame, a grayscale texture and depth with holes; and "legacy", the earlier
far-away camera that sees the whole table and floor at about 3 mm per pixel. Lighting, shades
and noise vary with the `seed` given to `render`, the PhoXi's rig with the `world_seed`
(deterministically: the same world state and seeds give the same frame).

Conventions: pixel (u, v) = (column, row), integers at pixel centres, v down.
`world_from_camera` is the OpenCV camera frame (x right, y down, z forward along the
optical axis) in world coordinates; depth is metres along the optical axis (camera z).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from . import model as world_model  # noqa: E402
from . import phoxi  # noqa: E402

CAMERAS = ("phoxi", "legacy")


@dataclass
class Frame:
    rgb: np.ndarray                 # (H, W, 3) uint8
    depth: np.ndarray               # (H, W) float32, metres along the optical axis
    intrinsics: tuple               # (fx, fy, cx, cy) in pixels
    world_from_camera: np.ndarray   # (4, 4): the pose the frame carries (the PhoXi's: as calibrated, not the true one)
    seed: int = 0
    classes: np.ndarray | None = None  # (H, W) what each pixel shows (phoxi's classes; evaluation and benches only)


class Camera:
    """Renders a World (its model and current data) from the overhead camera."""

    def __init__(self, world, width: int | None = None, height: int | None = None, pos=None, target=None,
                 fovy: float | None = None, kind: str = "phoxi"):
        if kind not in CAMERAS:
            raise ValueError(f"camera {kind!r} is not one of {', '.join(CAMERAS)}")
        self.world, self.kind = world, kind
        legacy = kind == "legacy"
        self.width = int(width or (640 if legacy else phoxi.WIDTH))
        self.height = int(height or (480 if legacy else phoxi.HEIGHT))
        m = world.model
        self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "overhead")
        self.pos = np.asarray((world_model.CAM_POS if legacy else phoxi.NOMINAL_POS) if pos is None else pos, float)
        self.target = np.asarray((world_model.CAM_TARGET if legacy else phoxi.NOMINAL_TARGET) if target is None else target, float)
        if fovy is None:  # the PhoXi's focal length, scaled with the frame's width
            fx = phoxi.FX * self.width / phoxi.WIDTH
            fovy = world_model.CAM_FOVY if legacy else float(np.degrees(2 * np.arctan(self.height / 2 / fx)))
        self.fovy = float(fovy)
        right, up, fwd = world_model.camera_axes(self.pos, self.target)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.column_stack([right, -up, fwd]), self.pos  # OpenCV camera axes in world
        self.nominal = T
        m.cam_fovy[self.cam_id] = self.fovy
        m.cam_mode[self.cam_id] = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
        self._place(T)
        self.world_from_camera = T
        fy = (self.height / 2) / np.tan(np.radians(self.fovy) / 2)
        self.intrinsics = (float(fy), float(fy), self.width / 2 - 0.5, self.height / 2 - 0.5)
        if m.vis.global_.offwidth < self.width or m.vis.global_.offheight < self.height:
            m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.width)
            m.vis.global_.offheight = max(m.vis.global_.offheight, self.height)
        samples = m.vis.quality.offsamples
        if not legacy:  # no multisampling: the PhoXi's own noise is coarser than any aliasing, and it costs a third
            m.vis.quality.offsamples = 0
        self._renderer = mujoco.Renderer(m, self.height, self.width)
        m.vis.quality.offsamples = samples
        self._base = self._snapshot_visuals()
        self._speckle: dict[int, np.ndarray] = {}  # the foam's texture per cell (world seed): it does not move

    def _place(self, world_from_camera: np.ndarray) -> None:
        """Put the rendering camera at `world_from_camera` (OpenCV axes); `project` follows it."""
        self.R, self.pos = world_from_camera[:3, :3].copy(), world_from_camera[:3, 3].copy()
        R_mj = self.R @ np.diag([1.0, -1.0, -1.0])  # MuJoCo's camera looks along -z, y up
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, R_mj.ravel())
        self.world.model.cam_pos[self.cam_id] = self.pos
        self.world.model.cam_quat[self.cam_id] = q

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # --- geometry -----------------------------------------------------------------------
    def project(self, points_world) -> np.ndarray:
        """Pixels (K, 2) = (u, v) of world points (K, 3) (or (2,) for one point)."""
        p = np.atleast_2d(np.asarray(points_world, float))
        c = (p - self.pos) @ self.R
        fx, fy, cx, cy = self.intrinsics
        uv = np.stack([fx * c[:, 0] / c[:, 2] + cx, fy * c[:, 1] / c[:, 2] + cy], 1)
        return uv[0] if np.ndim(points_world) == 1 else uv

    def depth_of(self, points_world) -> np.ndarray:
        """Camera-z (metres) of world points, comparable with the depth image."""
        p = np.atleast_2d(np.asarray(points_world, float))
        return (p - self.pos) @ self.R[:, 2]

    # --- appearance ---------------------------------------------------------------------
    def _snapshot_visuals(self) -> dict:
        m = self.world.model
        return {"light_diffuse": m.light_diffuse.copy(), "light_pos": m.light_pos.copy(),
                "light_ambient": m.light_ambient.copy(), "mat_rgba": m.mat_rgba.copy(),
                "headlight": (m.vis.headlight.ambient.copy(), m.vis.headlight.diffuse.copy())}

    def _appearance(self, seed: int) -> dict:
        """Per-seed lighting and shades (applied to the model's visual fields only)."""
        m, b = self.world.model, self._base
        rng = np.random.default_rng([int(seed), 4242])
        m.light_diffuse[:] = b["light_diffuse"]
        m.light_pos[:] = b["light_pos"]
        m.mat_rgba[:] = b["mat_rgba"]
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, "key")
        fill = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, "fill")
        m.light_diffuse[key] = rng.uniform(0.40, 0.75)
        m.light_diffuse[fill] = rng.uniform(0.08, 0.30)
        m.light_pos[key, :2] = b["light_pos"][key, :2] + rng.uniform(-0.4, 0.4, 2)
        amb = rng.uniform(0.15, 0.32)
        m.vis.headlight.ambient[:] = amb
        m.vis.headlight.diffuse[:] = rng.uniform(0.10, 0.30)
        mat = lambda s: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, s)
        g = rng.uniform(0.11, 0.22)
        tint = rng.uniform(-0.01, 0.01, 3)
        m.mat_rgba[mat("foam"), :3] = np.clip(g + tint, 0, 1)
        m.mat_rgba[mat("cardboard"), :3] = np.clip(rng.uniform(0.22, 0.34) + np.array([0.03, 0.01, -0.02]), 0, 1)
        w = rng.uniform(0.82, 0.97)
        m.mat_rgba[mat("cable"), :3] = w
        m.mat_rgba[mat("plug"), :3] = min(1.0, w + 0.03)
        return {"saturation": rng.uniform(0.0, 0.25), "gain": rng.uniform(0.9, 1.1),
                "offset": rng.uniform(-6, 6), "noise": rng.uniform(1.5, 5.0),
                "vignette": rng.uniform(0.0, 0.25), "depth_noise": rng.uniform(0.0005, 0.0015),
                "rng": rng}

    def _add_plugs(self, scene):
        P = self.world.cable_points()
        rgba = np.append(self.world.model.mat_rgba[
            mujoco.mj_name2id(self.world.model, mujoco.mjtObj.mjOBJ_MATERIAL, "plug"), :3], 1.0)
        for end, nb in ((0, 1), (-1, -2)):
            if scene.ngeom >= scene.maxgeom:
                break
            d = P[end] - P[nb]
            d /= max(np.linalg.norm(d), 1e-9)
            side = np.cross([0, 0, 1.0], d)
            if np.linalg.norm(side) < 1e-6:
                side = np.array([1.0, 0, 0])
            side /= np.linalg.norm(side)
            up = np.cross(d, side)
            mat = np.column_stack([d, side, up])
            centre = P[end] + d * (world_model.PLUG_LENGTH / 2 - 0.004)
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX,
                                np.array([world_model.PLUG_LENGTH / 2, 0.0055, 0.004]), centre,
                                mat.ravel(), rgba.astype(np.float32))
            scene.ngeom += 1

    def render(self, seed: int = 0, noise: bool = True, world_seed: int = 0) -> Frame:
        """Render the world's current state. `seed` picks lighting, shades and noise; for the
        PhoXi, `world_seed` picks the cell's rig (services/world/phoxi.py)."""
        if self.kind == "phoxi":
            return self._render_phoxi(seed, noise, world_seed)
        look = self._appearance(seed)
        r = self._renderer
        data = self.world.data
        # lights are placed from the model in data (light_xpos): recompute them for this
        # seed's lighting, else a render shows whatever the last mj_forward left there
        mujoco.mj_camlight(self.world.model, data)
        r.update_scene(data, camera=self.cam_id)
        self._add_plugs(r.scene)
        rgb = r.render().astype(np.float32)
        r.enable_depth_rendering()
        r.update_scene(data, camera=self.cam_id)
        self._add_plugs(r.scene)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        if noise:
            rng = look["rng"]
            lum = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
            rgb = lum[..., None] + look["saturation"] * (rgb - lum[..., None])
            H, W = lum.shape
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            rr = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
            rgb = rgb * (1 - look["vignette"] * rr / 2)[..., None]
            rgb = rgb * look["gain"] + look["offset"]
            n = rng.normal(0, look["noise"], size=(H, W, 1)).astype(np.float32)
            rgb = rgb + n + rng.normal(0, look["noise"] * 0.2, size=(H, W, 3)).astype(np.float32)
            depth = depth + rng.normal(0, look["depth_noise"], size=depth.shape).astype(np.float32)
        rgb8 = np.clip(rgb, 0, 255).astype(np.uint8)
        return Frame(rgb8, depth.astype(np.float32), self.intrinsics, self.world_from_camera.copy(),
                     int(seed))

    # --- the PhoXi ---------------------------------------------------------------------
    def use_rig(self, world_seed: int) -> phoxi.Rig:
        """Put the camera where the cell of `world_seed` has it (its true pose); `project`
        then gives that camera's pixels. `render` does this itself."""
        r = phoxi.rig(world_seed)
        if self.kind == "phoxi":
            self._place(self.nominal @ r.true_from_nominal)
        return r

    def _render_phoxi(self, seed: int, noise: bool, world_seed: int) -> Frame:
        r = self.use_rig(world_seed)
        m, data = self.world.model, self.world.data
        m.mat_rgba[self._mat("foam"), :3] = r.foam_grey
        m.mat_rgba[self._mat("cardboard"), :3] = np.array([0.30, 0.28, 0.25]) * 0.7
        m.mat_rgba[self._mat("cable"), :3] = r.cable_white
        rng = np.random.default_rng([int(seed), int(world_seed), 772])
        m.light_diffuse[self._light("key")] = 0.55 + 0.1 * rng.random()
        m.light_diffuse[self._light("fill")] = 0.2
        mujoco.mj_camlight(m, data)
        opt = mujoco.MjvOption()
        opt.flexgroup[:] = 0  # the cable is drawn smooth, by `_extras`
        opt.geomgroup[1] = 0  # the grippers too, as part of the robot
        shadows = m.light_castshadow.copy()
        m.light_castshadow[:] = 0  # the scanner lights the scene from where it looks: no cast shadows
        rend = self._renderer
        try:
            rend.update_scene(data, camera=self.cam_id, scene_option=opt)
            self._extras(rend.scene, r)
            lum = rend.render().astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
            rend.update_scene(data, camera=self.cam_id, scene_option=opt)
            kinds = self._extras(rend.scene, r)
            clean, classes = self._depth_and_classes(kinds)
        finally:
            m.light_castshadow[:] = shadows
        if noise:
            if world_seed not in self._speckle:
                self._speckle = {world_seed: phoxi.speckle(r, world_seed, lum.shape)}
            grey = phoxi.intensity(lum, classes, r, self._speckle[world_seed], rng)
            depth = phoxi.depth(clean, classes, r, rng)
        else:
            grey = np.clip(lum, 0, 255).astype(np.uint8)
            depth = np.where(np.isin(classes, (phoxi.ROBOT, phoxi.FAR, phoxi.BACKGROUND)), 0.0, clean).astype(np.float32)
        reported = self.nominal @ r.true_from_nominal @ r.reported_from_true
        return Frame(np.repeat(grey[..., None], 3, axis=2), depth, self.intrinsics, reported, int(seed), classes)

    def _mat(self, name: str) -> int:
        return mujoco.mj_name2id(self.world.model, mujoco.mjtObj.mjOBJ_MATERIAL, name)

    def _light(self, name: str) -> int:
        return mujoco.mj_name2id(self.world.model, mujoco.mjtObj.mjOBJ_LIGHT, name)

    def _depth_and_classes(self, kinds: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """One pass for metric depth and what each pixel shows (phoxi's classes): the scene
        drawn in segment colours, both buffers read back (as mujoco.Renderer does for each)."""
        rend, m = self._renderer, self.world.model
        flags = rend._scene.flags.copy()
        rend._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        rend._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        if rend._gl_context:
            rend._gl_context.make_current()
        mujoco.mjr_render(rend._rect, rend._scene, rend._mjr_context)
        ids = np.empty((self.height, self.width, 3), np.uint8)
        z = np.empty((self.height, self.width), np.float32)
        mujoco.mjr_readPixels(ids, z, rend._rect, rend._mjr_context)
        np.copyto(rend._scene.flags, flags)
        ids, z = np.flipud(ids), np.flipud(z)
        near, far = np.float32(m.vis.map.znear * m.stat.extent), np.float32(m.vis.map.zfar * m.stat.extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        depth = (d / (z.astype(np.float64) + c)).astype(np.float32)  # reversed-Z back to metres
        seg = ids[..., 0].astype(np.int64) + ids[..., 1].astype(np.int64) * 256 + ids[..., 2].astype(np.int64) * 65536
        lut = np.asarray([phoxi.BACKGROUND] + kinds, np.int64)
        classes = lut[np.clip(seg, 0, len(lut) - 1)]
        return depth, classes

    def _model_kind(self, g) -> int:
        """The class of a geom of the model in the depth pass."""
        if g.objtype != mujoco.mjtObj.mjOBJ_GEOM:
            return phoxi.FAR
        name = mujoco.mj_id2name(self.world.model, mujoco.mjtObj.mjOBJ_GEOM, g.objid) or ""
        if name == "table":
            return phoxi.FOAM
        if name.startswith("ext_"):
            return phoxi.CARDBOARD
        return phoxi.FAR  # the floor and the table's leg

    def _extras(self, scene, r: phoxi.Rig) -> list[int]:
        """Draw the cable as a smooth tube, its plugs, and the robot's arms and grippers into
        `scene`; return each scene geom's class for the depth pass (by segment id)."""
        kinds = [self._model_kind(scene.geoms[i]) for i in range(scene.ngeom)]
        for i in range(scene.ngeom):
            scene.geoms[i].segid = i
        P = self.world.cable_points()
        m = self.world.model
        cable_rgba = np.append(m.mat_rgba[self._mat("cable"), :3], 1.0).astype(np.float32)
        plug_rgba = np.append(np.minimum(1.0, m.mat_rgba[self._mat("cable"), :3] + 0.04), 1.0).astype(np.float32)

        def add(kind: int, gtype, size, pos, mat, rgba) -> None:
            if scene.ngeom >= scene.maxgeom:
                return
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, gtype, np.asarray(size, float), np.asarray(pos, float), np.asarray(mat, float).ravel(),
                                np.asarray(rgba, np.float32))
            g.segid = scene.ngeom
            g.specular, g.shininess = 0.35, 0.3
            scene.ngeom += 1
            kinds.append(kind)

        def tube(kind: int, a, b, radius: float, rgba) -> None:
            if scene.ngeom >= scene.maxgeom:
                return
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                np.asarray(rgba, np.float32))
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, np.asarray(a, float), np.asarray(b, float))
            g.segid = scene.ngeom
            g.specular, g.shininess = 0.35, 0.3
            scene.ngeom += 1
            kinds.append(kind)

        for a, b in zip(_smooth(P, 4)[:-1], _smooth(P, 4)[1:]):
            tube(phoxi.CABLE, a, b, world_model.CABLE_RADIUS, cable_rgba)
        for end, nb in ((0, 1), (-1, -2)):  # a USB plug, ~45 mm x 11 mm, on each end
            d = P[end] - P[nb]
            d /= max(np.linalg.norm(d), 1e-9)
            side = np.cross([0, 0, 1.0], d)
            side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0, 0])
            add(phoxi.PLUG, mujoco.mjtGeom.mjGEOM_BOX, (0.0225, 0.0055, 0.0042), P[end] + d * 0.018,
                np.column_stack([d, side, np.cross(d, side)]), plug_rgba)
        grey, dark = np.array([0.80, 0.80, 0.82, 1.0]), np.array([0.42, 0.43, 0.45, 1.0])
        for arm in range(2):
            sgn = -1.0 if arm == 0 else 1.0
            hand, yaw = self.world.hand_pose(arm)
            shoulder = np.array([sgn * 0.20, -0.52, 0.40])
            wrist = hand + np.array([0.0, 0.0, 0.16])
            elbow = (shoulder + wrist) / 2 + np.array([sgn * r.elbow_out[arm], 0.0, r.elbow_up[arm]])
            tube(phoxi.ROBOT, shoulder, elbow, 0.05, grey)
            tube(phoxi.ROBOT, elbow, wrist, 0.04, grey)
            rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
            add(phoxi.ROBOT, mujoco.mjtGeom.mjGEOM_BOX, (0.024, 0.034, 0.040), hand + [0, 0, 0.095], rot, grey)
            add(phoxi.ROBOT, mujoco.mjtGeom.mjGEOM_BOX, (0.014, 0.028, 0.014), hand + [0, 0, 0.042], rot, dark)
            for k in (1, -1):
                add(phoxi.ROBOT, mujoco.mjtGeom.mjGEOM_BOX, (0.010, world_model.FINGER_HALF, 0.016),
                    hand + rot @ [0, k * world_model.FINGER_OPEN, 0.014], rot, dark)
        add(phoxi.ROBOT, mujoco.mjtGeom.mjGEOM_BOX, (0.17, 0.12, 0.30), (0.0, -0.64, 0.30), np.eye(3), grey)
        return kinds


def _smooth(P: np.ndarray, per_segment: int) -> np.ndarray:
    """The centre line through the vertices as a Catmull-Rom spline, `per_segment` points a
    segment: the cable looks round, not a polygon of 19 mm straight pieces."""
    Q = np.vstack([2 * P[0] - P[1], P, 2 * P[-1] - P[-2]])
    t = np.arange(per_segment, dtype=float)[:, None] / per_segment
    out = []
    for i in range(1, len(Q) - 2):
        p0, p1, p2, p3 = Q[i - 1], Q[i], Q[i + 1], Q[i + 2]
        out.append(0.5 * (2 * p1 + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t ** 3))
    out.append(P[-1:])
    return np.vstack(out)
