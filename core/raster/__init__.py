"""Batched rendering of the hybrid model: depth, mask, RGB, uncertainty, normals, face ids.

``get_rasterizer()`` returns the default backend; every backend implements :class:`Rasterizer`.
"""

from .base import Rasterizer, RenderOutput, get_rasterizer

__all__ = ["Rasterizer", "RenderOutput", "get_rasterizer"]
