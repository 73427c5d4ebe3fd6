"""A self-contained Blender scene to render from: camera from K, textured objects, lights, world.

:class:`RenderScene` creates its own ``bpy`` scene (it never touches the user's scenes, so the
add-on can use it inside an open Blender session) and removes everything it created on
:meth:`RenderScene.close`. Objects get an instance id (1..63) that the geometry pass turns into
exact instance masks (see :mod:`.passes`).
"""

from __future__ import annotations

import shutil
import tempfile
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
        move and scale their area lights."""
        sh = self.scene.display.shading
        sh.studiolight_rotate_z = float(np.clip(angle, -np.pi, np.pi))
        self.intensity = float(intensity)
        if self._lights:
            import mathutils

            for i, ob in enumerate(self._lights):
                a = angle + (0.8 if i == 0 else -2.2)
                ob.location = (2.0 * np.cos(a), 2.0 * np.sin(a), 2.5 if i == 0 else 1.5)
                direction = -mathutils.Vector(ob.location)
                ob.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
                ob.data.energy = (60.0 if i == 0 else 25.0) * intensity

    def close(self) -> None:
        """Remove every datablock this scene created, and its temporary folder."""
        import bpy

        if self.scene is None:
            return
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
