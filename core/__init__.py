"""The method: cameras, poses, metrics, sequence I/O, rasteriser, hybrid model, pose engine.

Torch and numpy only; nothing here imports bpy, directly or indirectly (a test enforces it),
so estimation runs on a robot with no Blender.
"""
