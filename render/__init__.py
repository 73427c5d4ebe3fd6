"""Blender side (imports bpy): synthetic RGB-D sequences, posed references, icosphere views and
inspection renders from real textured scans. Runs with the PyPI ``bpy`` module or inside
``blender -b``.
"""
