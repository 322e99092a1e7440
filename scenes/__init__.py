"""Built-in scenes of ssf_taichi, one module per scene (`import scenes.drum2d`).

Each module follows the scene contract of `ssf_taichi.scene` (NAME, DESCRIPTION, PARAMS,
DEFAULT_RUN, SMOKE_TEST, build). `ssf_taichi.scene.load_scene(name)` imports them by module
name; a scene file of your own is loaded by its path instead (`python -m ssf_taichi scene
my_scene.py`). Modules here are never imported by the package itself at import time, and the
scenes do not import each other: shared builders live in `ssf_taichi.drums`.
"""
