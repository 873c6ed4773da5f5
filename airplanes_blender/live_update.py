"""Planes that appear and grow while an online reconstruction runs (``--online``).

The worker announces each intermediate result folder (a progress line with ``partial``, see
core/progress.py); :meth:`LivePlanes.apply` brings the scene to it *in place*: one object per
stable plane id (planes.json ``track_id``) in a collection "<capture> (live)", its mesh data
replaced, its material recoloured and its custom properties updated when the plane grows; new
ids get new objects (built as the normal import builds them); ids that vanished are removed.
:meth:`LivePlanes.discard` removes everything it made: the job follow loop calls it when the run
ends, before the final result is imported the normal way (so the scene ends as a normal import
leaves it), and when a run fails or is cancelled (so the scene is as it was before).
"""

from __future__ import annotations

import json
import os

import bpy

from .compat import set_base_color
from .plane_objects import remove_plane_object
from .result_data import PLANES_JSON, ResultError, read_result
from .result_import import (
    add_embedding_colors,
    capture_frame,
    fill_mesh,
    new_plane_object,
    plane_name,
    plane_rgba,
    set_plane_properties,
)

TRACK_ID = "track_id"


def _track_ids(directory: str) -> dict[int, int]:
    """planes.json id -> track_id (a result without track ids: the id itself)."""
    try:
        with open(os.path.join(directory, PLANES_JSON), encoding="utf-8") as fh:
            planes = json.load(fh)["planes"]
        return {int(p["id"]): int(p.get(TRACK_ID, p["id"])) for p in planes}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ResultError(f"{directory}: unreadable {PLANES_JSON}: {exc}") from None


def _remove(blocks, block) -> None:
    try:
        blocks.remove(block)
    except (ReferenceError, RuntimeError):  # already removed (the user deleted it)
        pass


class LivePlanes:
    """The live objects of one running job in ``scene``."""

    def __init__(self, scene: bpy.types.Scene):
        self.scene_name = scene.name
        self.collection: bpy.types.Collection | None = None
        self.objects: dict[int, bpy.types.Object] = {}
        self._frame = None
        self._own: list = []  # the collection and frame empty this made: (bpy.data.xxx, block)
        self.updates = 0

    def apply(self, directory: str) -> None:
        """Bring the live objects to the result folder ``directory`` (ResultError if unreadable)."""
        data = read_result(directory)
        tracks = _track_ids(directory)
        if self.collection is None:
            self._make_collection(data)
        seen = set()
        for plane in data.planes:  # one step per plane, not per vertex
            track = tracks.get(plane.id, plane.id)
            seen.add(track)
            obj = self.objects.get(track)
            if obj is None:
                self._add(track, plane)
            else:
                self._replace(obj, plane)
            self.objects[track][TRACK_ID] = track
        for track in [t for t in self.objects if t not in seen]:
            remove_plane_object(self.objects.pop(track))
        self.updates += 1

    def discard(self) -> None:
        """Remove every object, mesh, material, collection and frame this made."""
        for obj in list(self.objects.values()):
            remove_plane_object(obj)
        self.objects.clear()
        for blocks, block in reversed(self._own):  # the frame empty before its collection
            _remove(blocks, block)
        self._own.clear()
        self.collection = self._frame = None

    # -- helpers --------------------------------------------------------------------------------

    def _make_collection(self, data) -> None:
        scene = bpy.data.scenes.get(self.scene_name) or bpy.context.scene
        self.collection = bpy.data.collections.new(f"{data.capture_name} (live)")
        self._own.append((bpy.data.collections, self.collection))
        scene.collection.children.link(self.collection)
        created: list = []
        self._frame = capture_frame(data, self.collection, created)
        self._own.extend(created)  # empty when the imported cameras' frame is reused

    def _add(self, track: int, plane) -> None:
        created: list = []
        obj = new_plane_object(plane, created)
        self.collection.objects.link(obj)
        obj.parent = self._frame
        self.objects[track] = obj

    @staticmethod
    def _replace(obj: bpy.types.Object, plane) -> None:
        old = obj.data
        mesh = bpy.data.meshes.new(plane_name(plane))
        fill_mesh(mesh, plane.vertices, plane.faces)
        if plane.embedding_rgb is not None:
            add_embedding_colors(mesh, plane.embedding_rgb)
        for material in old.materials:
            set_base_color(material, plane_rgba(plane))
            mesh.materials.append(material)
        obj.data = mesh
        _remove(bpy.data.meshes, old)
        obj.location = plane.centroid
        obj.color = plane_rgba(plane)
        set_plane_properties(obj, plane)
