"""The synthetic renderer's parts, run by :class:`pointfusion.data.synthetic.SyntheticScenes` (the public API).

- :mod:`.scene_layout`: a seed -> its packed scene (geometry, materials, lights, camera, look), on the CPU;
- :mod:`.slots`: the packed scene's row layout, shared by the others;
- :mod:`.raycast`: camera rays, frustum culling, ray-primitive intersections, surface normals and texture
  coordinates, batched on the rendering device;
- :mod:`.shading`: textures (procedural, or :mod:`.photos`), sky, direct light and shadows;
- :mod:`.sensor`: lens blur, image noise, and the depth sensor's noise and holes.

The scene of a seed is fixed by the order of the random draws in :mod:`.scene_layout`; the per-pixel noise of
:mod:`.sensor` by the per-image device generators the renderer passes in. Keep both when editing.
"""
