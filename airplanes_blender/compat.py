"""The few places where Blender 4.2 LTS and 5.x differ for this extension, in one file."""

from __future__ import annotations

import bpy


def has_progress_widget() -> bool:
    """``UILayout.progress`` (a progress bar inside a panel) exists from Blender 4.0 on."""
    return "progress" in bpy.types.UILayout.bl_rna.functions


def set_base_color(material: bpy.types.Material, rgba: tuple[float, float, float, float]) -> None:
    """Give ``material`` the colour ``rgba`` in Solid view and in renders (Principled BSDF).

    Before 5.0 a new material has no node tree until ``use_nodes`` is set; in 5.0 every material
    has one and ``use_nodes`` is deprecated (always on), so it is only touched where it matters.
    """
    material.diffuse_color = rgba
    if bpy.app.version < (5, 0, 0) and not material.use_nodes:
        material.use_nodes = True
    tree = material.node_tree
    if tree is None:
        return
    bsdf = next((n for n in tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
        output = next((n for n in tree.nodes if n.type == "OUTPUT_MATERIAL"), None)
        if output is None:
            output = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])
    bsdf.inputs["Base Color"].default_value = rgba


def set_world_color(world: bpy.types.World, rgb: tuple[float, float, float],
                    strength: float = 1.0) -> None:
    """A plain background colour (ambient light in Cycles), with or without a node tree."""
    world.color = rgb
    if bpy.app.version < (5, 0, 0) and not world.use_nodes:
        world.use_nodes = True
    tree = world.node_tree
    if tree is None:
        return
    background = next((n for n in tree.nodes if n.type == "BACKGROUND"), None)
    if background is None:
        background = tree.nodes.new("ShaderNodeBackground")
        output = next((n for n in tree.nodes if n.type == "OUTPUT_WORLD"), None)
        if output is None:
            output = tree.nodes.new("ShaderNodeOutputWorld")
        tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    background.inputs["Color"].default_value = (*rgb, 1.0)
    background.inputs["Strength"].default_value = strength
