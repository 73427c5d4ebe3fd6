"""A self-contained Blender scene to render from: camera from K, textured objects, lights, world.

:class:`RenderScene` creates its own ``bpy`` scene (it never touches the user's scenes, so the
add-on can use it inside an open Blender session) and removes everything it created on
:meth:`RenderScene.close`. Objects get an instance id (1..63) that the geometry pass turns into
exact instance masks (see :mod:`.passes`).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .assets import TexturedMesh
from .camera import place_object, set_camera_intrinsics, set_camera_to_world

Engine = Literal["workbench", "cycles", "eevee"]
ENGINES = {"workbench": "BLENDER_WORKBENCH", "cycles": "CYCLES", "eevee": "BLENDER_EEVEE"}
MAX_INSTANCES = 63


def instance_color(k: int) -> tuple[float, float, float, float]:
    """Flat linear colour that encodes instance ``k`` (1..63) with levels 0, 1/3, 2/3, 1 per channel.

    The levels lie 1/3 apart, so the half-float precision of the GPU buffer cannot confuse them.
    """
    if not 1 <= k <= MAX_INSTANCES:
        raise ValueError(f"instance id must lie in 1..{MAX_INSTANCES}, got {k}")
    return ((k & 3) / 3.0, ((k >> 2) & 3) / 3.0, ((k >> 4) & 3) / 3.0, 1.0)


def decode_instances(rgba: np.ndarray) -> np.ndarray:
    """(H, W, 4) float flat-colour render -> (H, W) int16 instance ids (0 = background)."""
    q = np.clip(np.rint(rgba[..., :3] * 3.0), 0, 3).astype(np.int16)
    ids = q[..., 0] + 4 * q[..., 1] + 16 * q[..., 2]
    return np.where(rgba[..., 3] > 0.5, ids, 0).astype(np.int16)


@dataclass(frozen=True)
class LightRig:
    """Up to 4 directional lights plus ambient, in world axes (z up), linear RGB.

    Workbench renders it as a studio light of its own (a ``.sl`` file in the scene's temporary
    folder, loaded into Blender's studio-light list and removed again on close, so the user's
    preferences and config folder are never touched); Cycles / EEVEE give the first two
    directions and colours to their two area lights.
    """

    directions: tuple[tuple[float, float, float], ...]
    """unit vectors from the scene towards each light"""
    colors: tuple[tuple[float, float, float], ...]
    """diffuse colour (strength) of each light"""
    ambient: tuple[float, float, float] = (0.0, 0.0, 0.0)
    intensity: float = 1.0
    """scales every light (Workbench's studio-light intensity)"""
    background_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """multiplies the world colour (the unlit background stands for walls lit by the same light)"""

    def studio_light_text(self) -> str:
        """The rig as a Blender studio light file (format of ``bpy.ops.preferences.studiolight_new``)."""
        lines = ["Version 1"] + [f"light_ambient.{a} {v:.6f}" for a, v in zip("xyz", self.ambient)]
        for i in range(4):
            on = i < len(self.directions)
            # Studio lights live in a y-up frame: world (x, y, z) is studio (x, z, -y) (measured on
            # lit planes with world-space lighting on; a rotation, so handedness is kept).
            w = self.directions[i] if on else (0.0, 0.0, 0.0)
            vec = (w[0], w[2], -w[1])
            col = self.colors[i] if on else (0.0, 0.0, 0.0)
            lines += [f"light[{i}].flag {int(on)}", f"light[{i}].smooth 0.300000"]
            lines += [f"light[{i}].col.{a} {v:.6f}" for a, v in zip("xyz", col)]
            lines += [f"light[{i}].spec.{a} {0.3 * v:.6f}" for a, v in zip("xyz", col)]  # mild highlights
            lines += [f"light[{i}].vec.{a} {v:.6f}" for a, v in zip("xyz", vec)]
        return "\n".join(lines) + "\n"


class RenderScene:
    """A Blender scene owned by this object.

    Args:
        K: (3, 3) intrinsics.
        width, height: image size.
        engine: appearance engine for the RGB pass; depth and masks always come from Workbench.
        samples: samples for Cycles / EEVEE.
        background: linear RGB world colour.
        aa: Workbench anti-aliasing of the RGB pass: "edges" (blend instance boundaries after
            the render, fast), "fxaa" (Blender's FXAA, slow on llvmpipe) or "off".
    """

    def __init__(self, K: np.ndarray, width: int, height: int, engine: Engine = "workbench",
                 samples: int = 16, background: tuple[float, float, float] = (0.05, 0.05, 0.05),
                 name: str = "uapose_render", aa: Literal["edges", "fxaa", "off"] = "edges") -> None:
        import bpy

        if aa not in ("edges", "fxaa", "off"):
            raise ValueError(f"aa: expected 'edges', 'fxaa' or 'off', got {aa!r}")
        self.aa = aa
        if engine not in ENGINES:
            raise ValueError(f"engine: expected one of {sorted(ENGINES)}, got {engine!r}")
        self.engine = engine
        self.samples = int(samples)
        self.tmp = Path(tempfile.mkdtemp(prefix="uapose_render_"))
        self.scene = bpy.data.scenes.new(name)
        self._owned: list[tuple[str, object]] = []
        self._mesh_data: dict[int, object] = {}
        self.objects: dict[str, object] = {}
        self.instance_ids: dict[str, int] = {}
        sc = self.scene
        sc.render.engine = ENGINES["workbench"]
        sc.render.use_compositing = False
        sc.render.use_sequencer = False
        sc.render.dither_intensity = 0.0
        sc.render.use_persistent_data = True
        sc.view_settings.view_transform = "Standard"
        sc.view_settings.look = "None"
        sc.view_settings.exposure = 0.0
        sc.view_settings.gamma = 1.0
        sc.view_layers[0].use_pass_z = True
        world = bpy.data.worlds.new(name + "_world")
        world.color = background
        self.background = tuple(float(c) for c in background)
        self._own("worlds", world)
        sc.world = world
        cam_data = bpy.data.cameras.new(name + "_camera")
        cam_data.clip_start = 0.01
        cam_data.clip_end = 100.0
        self._own("cameras", cam_data)
        self.camera = bpy.data.objects.new(name + "_camera", cam_data)
        self._own("objects", self.camera)
        sc.collection.objects.link(self.camera)
        sc.camera = self.camera
        set_camera_intrinsics(sc, self.camera, K, width, height)
        self.width, self.height = int(width), int(height)
        self.K = np.asarray(K, np.float64).copy()
        sh = sc.display.shading
        sh.show_shadows = False
        sh.show_cavity = False
        sh.show_object_outline = False
        sh.show_specular_highlight = True
        sh.use_world_space_lighting = True
        self._lights: list = []
        self._rig: LightRig | None = None
        self._studio_light = None  # the loaded studio light of the current rig (Workbench)
        self._rig_count = 0
        if engine in ("cycles", "eevee"):
            self._setup_lights()
        self.set_lighting(0.0, 1.0)

    # ----------------------------------------------------------------- construction

    def _own(self, collection: str, datablock) -> None:
        self._owned.append((collection, datablock))

    def _setup_lights(self) -> None:
        import bpy

        sc = self.scene
        world = sc.world
        world.use_nodes = True
        bg = world.node_tree.nodes.get("Background")
        if bg is not None:
            bg.inputs["Color"].default_value = (*world.color, 1.0)
            bg.inputs["Strength"].default_value = 1.0
        for i, (energy, size) in enumerate(((60.0, 1.0), (25.0, 2.0))):
            data = bpy.data.lights.new(f"{sc.name}_light{i}", "AREA")
            data.energy = energy
            data.size = size
            self._own("lights", data)
            ob = bpy.data.objects.new(f"{sc.name}_light{i}", data)
            self._own("objects", ob)
            sc.collection.objects.link(ob)
            self._lights.append(ob)
        if self.engine == "cycles":
            sc.cycles.samples = self.samples
            sc.cycles.device = "CPU"
            sc.cycles.use_denoising = False
            sc.cycles.seed = 0
        else:
            ee = sc.eevee
            ee.taa_render_samples = self.samples
            for attr, value in (("use_shadows", False), ("use_raytracing", False)):
                if hasattr(ee, attr):
                    setattr(ee, attr, value)

    def _make_image(self, texture: np.ndarray, name: str):
        import bpy

        h, w = texture.shape[:2]
        img = bpy.data.images.new(name, w, h, alpha=False)
        self._own("images", img)
        rgba = np.ones((h, w, 4), np.float32)
        rgba[..., :3] = texture[::-1].astype(np.float32) / 255.0  # Blender stores the bottom row first
        img.pixels.foreach_set(rgba.ravel())
        img.pack()  # keep the pixels with the datablock (it has no file)
        return img

    def _make_mesh_data(self, mesh: TexturedMesh):
        import bpy

        key = id(mesh)
        if key in self._mesh_data:
            return self._mesh_data[key]
        V, F = mesh.vertices, mesh.faces
        me = bpy.data.meshes.new(mesh.name)
        self._own("meshes", me)
        me.vertices.add(len(V))
        me.vertices.foreach_set("co", V.ravel())
        me.loops.add(F.size)
        me.loops.foreach_set("vertex_index", F.ravel())
        me.polygons.add(len(F))
        me.polygons.foreach_set("loop_start", np.arange(0, F.size, 3, dtype=np.int32))
        mat = bpy.data.materials.new(mesh.name)
        self._own("materials", mat)
        if mat.node_tree is None:
            mat.use_nodes = True
        nt = mat.node_tree
        bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
        bsdf.inputs["Roughness"].default_value = 0.6
        if mesh.texture is not None and mesh.uv is not None:
            uv = me.uv_layers.new(name="UVMap")
            uv.data.foreach_set("uv", mesh.uv.reshape(-1))
            tex = nt.nodes.new("ShaderNodeTexImage")
            tex.image = self._make_image(mesh.texture, mesh.name + "_texture")
            tex.interpolation = "Closest" if mesh.closest else "Linear"
            nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
            nt.nodes.active = tex
            mat.diffuse_color = (1.0, 1.0, 1.0, 1.0)
        else:
            bsdf.inputs["Base Color"].default_value = (*mesh.color, 1.0)
            mat.diffuse_color = (*mesh.color, 1.0)
        me.materials.append(mat)
        me.update()
        self._mesh_data[key] = me
        return me

    def add(self, mesh: TexturedMesh, name: str, instance_id: int | None = None):
        """Add ``mesh`` as object ``name`` (its data is shared between objects of the same mesh).

        Args:
            instance_id: 1..63 id in the instance map; default the next free one.
        Returns:
            the ``bpy`` object.
        """
        import bpy

        if name in self.objects:
            raise ValueError(f"object name {name!r} is already in the scene")
        if instance_id is None:
            used = set(self.instance_ids.values())
            instance_id = next(k for k in range(1, MAX_INSTANCES + 1) if k not in used)
        ob = bpy.data.objects.new(name, self._make_mesh_data(mesh))
        self._own("objects", ob)
        self.scene.collection.objects.link(ob)
        ob.color = instance_color(instance_id)
        ob.pass_index = instance_id
        self.objects[name] = ob
        self.instance_ids[name] = instance_id
        return ob

    # ----------------------------------------------------------------- per frame

    def set_pose(self, name: str, T_obj2cam: np.ndarray) -> None:
        """Place object ``name`` at the OpenCV pose ``T_obj2cam`` (4, 4) relative to the camera."""
        place_object(self.objects[name], T_obj2cam, self.camera)

    def set_world_pose(self, name: str, T_obj2world: np.ndarray) -> None:
        from .camera import _matrix

        self.objects[name].matrix_world = _matrix(T_obj2world)

    def set_camera(self, T_cam2world: np.ndarray) -> None:
        """Put the OpenCV camera frame at world pose ``T_cam2world`` (4, 4)."""
        set_camera_to_world(self.camera, T_cam2world)

    def set_visible(self, name: str, visible: bool) -> None:
        self.objects[name].hide_render = not visible

    def set_lighting(self, angle: float, intensity: float) -> None:
        """Lighting variation: rotate the light about the world z axis by ``angle`` (radians) and
        scale its strength by ``intensity``. Workbench rotates its studio light; Cycles / EEVEE
        move and scale their area lights. Applies to the light rig of :meth:`set_light_rig` when
        one is set (its intensity times ``intensity``), else to the default lights."""
        sh = self.scene.display.shading
        sh.studiolight_rotate_z = float(np.clip(angle, -np.pi, np.pi))
        rig = self._rig
        self.intensity = float(intensity) * (rig.intensity if rig is not None else 1.0)
        if self._lights:
            import mathutils

            for i, ob in enumerate(self._lights):
                if rig is None:
                    a = angle + (0.8 if i == 0 else -2.2)
                    ob.location = (2.0 * np.cos(a), 2.0 * np.sin(a), 2.5 if i == 0 else 1.5)
                    ob.data.color = (1.0, 1.0, 1.0)
                    ob.data.energy = (60.0 if i == 0 else 25.0) * intensity
                else:
                    j = min(i, len(rig.directions) - 1)
                    d = np.asarray(rig.directions[j], np.float64)
                    c, s_ = np.cos(angle), np.sin(angle)
                    d = np.array([c * d[0] - s_ * d[1], s_ * d[0] + c * d[1], d[2]])
                    ob.location = tuple(3.0 * d / np.linalg.norm(d))
                    col = np.asarray(rig.colors[j], np.float64) if j == i else np.zeros(3)
                    peak = float(col.max()) if col.max() > 0 else 1.0
                    ob.data.color = tuple(col / peak)
                    # Energy follows the rig's strength relative to Workbench's key (0.55 = the 60 W light).
                    ob.data.energy = 60.0 * peak / 0.55 * self.intensity
                direction = -mathutils.Vector(ob.location)
                ob.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()

    def set_light_rig(self, rig: LightRig | None) -> None:
        """Light the scene with ``rig`` from now on (None: back to the default lights).

        Takes effect with the next :meth:`set_lighting` call for Cycles / EEVEE; Workbench switches
        its studio light at once.
        """
        import bpy

        self._rig = rig
        tint = rig.background_tint if rig is not None else (1.0, 1.0, 1.0)
        world = self.scene.world
        world.color = tuple(b * t for b, t in zip(self.background, tint))
        if self.engine != "workbench":
            bg = world.node_tree.nodes.get("Background") if world.node_tree is not None else None
            if bg is not None:
                bg.inputs["Color"].default_value = (*world.color, 1.0)
            return
        prefs = bpy.context.preferences
        old = self._studio_light
        sh = self.scene.display.shading
        if rig is None:
            sh.studio_light = "Default"
            self._studio_light = None
        else:
            self._rig_count += 1
            path = self.tmp / f"{self.scene.name}_rig{self._rig_count % 2}.sl"  # alternate: never reload the name in use
            path.write_text(rig.studio_light_text())
            self._studio_light = prefs.studio_lights.load(str(path), "STUDIO")
            sh.studio_light = self._studio_light.name
        if old is not None:
            try:
                prefs.studio_lights.remove(old)
            except (ReferenceError, RuntimeError):
                pass

    def close(self) -> None:
        """Remove every datablock this scene created, and its temporary folder."""
        import bpy

        if self.scene is None:
            return
        if self._studio_light is not None:
            self.set_light_rig(None)
        for collection, block in reversed(self._owned):
            try:
                getattr(bpy.data, collection).remove(block)
            except (ReferenceError, RuntimeError):
                pass
        try:
            bpy.data.scenes.remove(self.scene)
        except (ReferenceError, RuntimeError):
            pass
        self.scene = None
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> "RenderScene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
