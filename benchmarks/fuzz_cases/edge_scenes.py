"""Scene files that are well formed but sit at an edge: degenerate geometry (zero-size shapes,
broken meshes, singular cameras, values below float precision), valid scenes that deserve a
warning, and odd but valid scenes that must simply run.
"""
from __future__ import annotations

from .common import BASE_TEXT, pick
from .scene_docs import base_doc, dump, edited, rich_doc, scene_case

# OBJ files: name -> text
COINCIDENT_OBJ = "v 0.2 0.3 0.2\nv 0.2 0.3 0.2\nv 0.2 0.3 0.2\nv 0.2 0.3 0.2\nf 1 2 3\nf 1 3 4\nf 2 3 4\n"
COLLINEAR_OBJ = "v 0 0 0\nv 0.05 0 0\nv 0.1 0 0\nf 1 2 3\n"
CUBE_OBJ = ("v -0.05 -0.05 -0.05\nv 0.05 -0.05 -0.05\nv 0.05 0.05 -0.05\nv -0.05 0.05 -0.05\n"
            "v -0.05 -0.05 0.05\nv 0.05 -0.05 0.05\nv 0.05 0.05 0.05\nv -0.05 0.05 0.05\n"
            "f 1 2 3 4\nf 5 8 7 6\nf 1 5 6 2\nf 2 6 7 3\nf 3 7 8 4\nf 5 1 4 8\n")
BROKEN_OBJS = {
    "empty": "",
    "no_faces": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n",
    "index_out_of_range": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 9\n",
    "index_zero": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 0 1 2\n",
    "negative_index": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf -1 -2 -100\n",
    "huge_index": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 99999999999999999999999\n",
    "two_vertex_face": "v 0 0 0\nv 0.1 0 0\nf 1 2\n",
    "text_index": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf a b c\n",
    "nan_vertex": "v 0 0 nan\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "overflow_vertex": "v 1e400 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "short_vertex": "v 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "latin1": "# caf\udce9\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "binary": None,
    "far_away": "v 1e30 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "long_line": "v 0 0 0 " + "1 " * 200000 + "\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
}


def _mesh_doc(path, scale=None, center=(0.25, 0.35, 0.25)):
    doc = base_doc()
    solid = {"shape": "mesh", "path": path, "center": list(center)}
    if scale is not None:
        solid["scale"] = scale
    doc["solids"] = [solid]
    return doc


DEGENERATE = [
    ("zero_box", "refuse", lambda: edited(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.35, 0.25], "size": [0, 0, 0]}]))),
    ("zero_sphere", "refuse", lambda: edited(base_doc(), ("solids", [{"shape": "sphere", "center": [0.25, 0.35, 0.25], "radius": 0}]))),
    ("zero_cylinder_zero_axis", "refuse", lambda: edited(base_doc(), ("solids", [
        {"shape": "cylinder", "center": [0.25, 0.35, 0.25], "radius": 0.05, "height": 0, "axis": [0, 0, 0]}]))),
    ("zero_fluid_box", "refuse", lambda: edited(base_doc(), ("fluid.blocks", [{"lower": [0.1, 0.1, 0.1], "upper": [0.1, 0.1, 0.1]}]))),
    ("zero_fluid_sphere", "refuse", lambda: edited(base_doc(), ("fluid.blocks", [{"shape": "sphere", "center": [0.2, 0.2, 0.2], "radius": 0}]))),
    ("zero_emitter", "refuse", lambda: edited(base_doc(), ("emitters", [{"shape": "box", "center": [0.25, 0.4, 0.25], "size": [0, 0, 0], "rate": 0.001}]))),
    ("screen_1x1", "refuse", lambda: edited(base_doc(), ("screen.resolution", [1, 1]))),
    ("screen_0x0", "refuse", lambda: edited(base_doc(), ("screen.resolution", [0, 0]))),
    ("coincident_mesh", "refuse", lambda: (_mesh_doc("coincident.obj"), {"coincident.obj": COINCIDENT_OBJ})),
    ("collinear_mesh", "clean", lambda: (_mesh_doc("collinear.obj"), {"collinear.obj": COLLINEAR_OBJ})),
    ("mesh_scale_tiny", "clean", lambda: (_mesh_doc("cube.obj", scale=1e-300), {"cube.obj": CUBE_OBJ})),
    ("mesh_is_folder", "refuse", lambda: (_mesh_doc("meshes"), {"meshes/keep.txt": "x"})),
    ("mesh_missing", "refuse", lambda: _mesh_doc("absent.obj")),
    ("camera_near_1e-30", "clean", lambda: edited(base_doc(), ("camera", {"near": 1e-30}))),
    ("camera_near_5e-324", "clean", lambda: edited(base_doc(), ("camera", {"near": 5e-324}))),
    ("camera_near_far_adjacent", "clean", lambda: edited(base_doc(), ("camera", {"near": 1.0, "far": 1.0000000000000002}))),
    ("camera_fov_tiny", "clean", lambda: edited(base_doc(), ("camera", {"fov_deg": 1e-300}))),
    ("camera_fov_179.9999", "clean", lambda: edited(base_doc(), ("camera", {"fov_deg": 179.99999999}))),
    ("camera_up_nearly_parallel", "clean", lambda: edited(base_doc(), ("camera", {
        "position": [0.25, 2, 0.25], "look_at": [0.25, 0, 0.2500001], "up": [0, 1, 0]}))),
    ("camera_up_tiny", "clean", lambda: edited(base_doc(), ("camera", {"up": [0, 1e-300, 0]}))),
    ("camera_position_far", "clean", lambda: edited(base_doc(), ("camera", {"position": [1e6, 1e6, 1e6], "far": 1e6}))),
    ("spacing_tiny_preview", "refuse", lambda: edited(base_doc(), ("screen.spacing", 1e-300), ("output.preview", True))),
    ("spacing_tiny", "clean", lambda: edited(base_doc(), ("screen.spacing", 1e-300))),
    ("preview_huge", "refuse", lambda: edited(base_doc(), ("screen.resolution", [8192, 8192]), ("screen.spacing", 1000),
                                             ("output.preview", True))),
    ("pressure_tolerance_1e-30", "refuse_or_warn", lambda: edited(base_doc(), ("pressure", {"tolerance": 1e-30}))),
    ("pressure_tolerance_5e-324", "refuse_or_warn", lambda: edited(base_doc(), ("pressure", {"tolerance": 5e-324, "max_iterations": 100000}))),
    ("keyframes_1e-300_apart", "refuse", lambda: edited(base_doc(), ("solids", [{"shape": "box", "size": [0.05, 0.05, 0.05], "motion": {
        "type": "keyframes", "keyframes": [{"time": 0, "position": [0.2, 0.35, 0.2]},
                                           {"time": 1e-300, "position": [0.3, 0.35, 0.3]}]}}]))),
    ("keyframes_emitter_1e-300_apart", "refuse", lambda: edited(base_doc(), ("emitters", [{"shape": "sphere", "radius": 0.02, "rate": 0.001,
        "motion": {"type": "keyframes", "keyframes": [{"time": 0, "position": [0.2, 0.4, 0.2]},
                                                      {"time": 1e-300, "position": [0.3, 0.4, 0.3]}]}}]))),
    ("keyframes_rotation_jump", "refuse_or_warn", lambda: edited(base_doc(), ("solids", [{"shape": "box", "size": [0.05, 0.05, 0.05], "motion": {
        "type": "keyframes", "keyframes": [{"time": 0, "position": [0.25, 0.35, 0.25]},
                                           {"time": 1e-12, "position": [0.25, 0.35, 0.25], "rotation_deg": [0, 1e6, 0]}]}}]))),
    ("foam_rate_1e300", "refuse_or_warn", lambda: edited(base_doc(), ("foam.rate", 1e300))),
    ("foam_rate_1.7e308", "refuse_or_warn", lambda: edited(base_doc(), ("foam.rate", 1.7976931348623157e308))),
    ("foam_capacity_huge", "refuse", lambda: edited(base_doc(), ("foam.max_particles", 10**18))),
    ("foam_lifetime_1e-300", "clean", lambda: edited(base_doc(), ("foam.lifetime", [1e-300, 1e-300]))),
    ("foam_lifetime_huge", "clean", lambda: edited(base_doc(), ("foam.lifetime", [1e300, 1e300]))),
    ("foam_ramps_collapsed", "clean", lambda: edited(base_doc(), ("foam.acceleration", [1.0, 1.0]), ("foam.weber", [0, 0]),
                                                    ("foam.curvature", [1e300, 1e300]))),
    ("filter_alpha_huge", "clean", lambda: edited(base_doc(), ("screen.filter", {"alpha": 3.4e38, "eta": 0, "max_size": 63}))),
    ("particle_radius_tiny", "clean", lambda: edited(base_doc(), ("screen.particle_radius", 1e-300))),
    ("gravity_huge", "clean3", lambda: edited(base_doc(), ("fluid.gravity", [0, -1e6, 0]))),
    ("gravity_tiny", "clean3", lambda: edited(base_doc(), ("fluid.gravity", [0, -1e-300, 0]))),
    ("vortex_huge", "clean3", lambda: edited(base_doc(), ("forces", [{"type": "vortex", "center": [0.25, 0.2, 0.25], "strength": 3.4e38,
                                                                   "softening": 1e-300}]))),
    ("spin_huge", "clean3", lambda: edited(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.35, 0.25], "size": [0.1, 0.05, 0.05],
                                                                 "motion": {"type": "rotate", "angular_velocity": 1e6}}]))),
    ("emitter_radius_tiny", "clean", lambda: edited(base_doc(), ("emitters", [{"shape": "sphere", "center": [0.25, 0.4, 0.25],
                                                                             "radius": 1e-300, "rate": 0.001}]))),
    ("emitter_fast", "clean3", lambda: edited(base_doc(), ("emitters", [{"shape": "nozzle", "center": [0.25, 0.4, 0.25], "radius": 0.02,
                                                                       "velocity": [0, -1e6, 0], "rate": 1e-6}]))),
    ("domain_min_extent", "clean", lambda: edited(base_doc(), ("domain", {"lower": [0, 0, 0], "upper": [0.001, 0.001, 0.001], "resolution": 4}),
                                                 ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [0.001, 0.0005, 0.001]}]))),
    ("domain_huge", "clean", lambda: edited(base_doc(), ("domain", {"lower": [-1e6, -1e6, -1e6], "upper": [1e6, 1e6, 1e6], "resolution": 4}),
                                           ("fluid.blocks", [{"lower": [-1e6, -1e6, -1e6], "upper": [1e6, -9e5, 1e6]}]))),
    ("domain_sliver", "clean", lambda: edited(base_doc(), ("domain", {"upper": [0.5, 0.001, 0.5], "resolution": 256}),
                                             ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [0.5, 0.0005, 0.5]}]))),
    ("dt_tiny", "clean", lambda: edited(base_doc(), ("time", {"dt": 4e-5, "fps": 25, "frames": 1}))),
    ("cfl_min", "clean", lambda: edited(base_doc(), ("time.cfl", 0.01))),
]
for _obj, _body in BROKEN_OBJS.items():
    DEGENERATE.append((f"obj_{_obj}", "refuse", (lambda n=_obj, b=_body: (_mesh_doc(f"{n}.obj"), {f"{n}.obj": b}))))


def gen_degenerate(rng, k):
    """Scenes that are well formed but degenerate: zero-size shapes, a 1x1 screen, coincident
    or broken meshes, singular cameras, tolerances and time gaps below float precision, rates
    and capacities past any use."""
    variant, expect, make = pick(rng, DEGENERATE, k, "degenerate")
    made = make()
    doc, files = made if isinstance(made, tuple) else (made, {})
    files = {name: (rng.randbytes(512) if body is None else
                    body.encode("utf-8", "surrogateescape")) for name, body in files.items()}
    return scene_case("degenerate", variant, expect, doc, files=files)


WARNINGS = [
    ("camera_looks_away", "warn", lambda: edited(base_doc(), ("camera", {"position": [0.25, 0.25, 2.0], "look_at": [0.25, 0.25, 5.0]}))),
    ("camera_behind_far_clip", "warn", lambda: edited(base_doc(), ("camera", {"position": [0.25, 0.3, 3.0], "look_at": [0.25, 0.1, 0.25],
                                                                           "near": 0.01, "far": 0.5}))),
    ("camera_inside_solid", "warn", lambda: edited(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.38, 0.4],
                                                                          "size": [0.2, 0.2, 0.15]}]),
                                                  ("camera", {"position": [0.25, 0.38, 0.42], "look_at": [0.25, 0.1, 0.1]}))),
    ("camera_inside_sphere", "warn", lambda: edited(base_doc(), ("solids", [{"shape": "sphere", "center": [0.25, 0.35, 0.25], "radius": 0.1}]),
                                                   ("camera", {"position": [0.25, 0.35, 0.25], "look_at": [0.25, 0.1, 0.5]}))),
    ("no_water_at_all", "warn", lambda: edited(base_doc(), ("fluid.blocks", []))),
    ("water_hidden_by_lid", "warn", lambda: edited(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.3, 0.25],
                                                                          "size": [0.5, 0.05, 0.5]}]),
                                                  ("camera", {"position": [0.25, 0.49, 0.25], "look_at": [0.25, 0.0, 0.2]}))),
    ("foam_rate_zero", "refuse_or_warn", lambda: edited(base_doc(), ("foam.rate", 0))),
    ("foam_capacity_zero", "refuse_or_warn", lambda: edited(base_doc(), ("foam.max_particles", 0))),
    ("water_in_solid", "warn", lambda: edited(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.1, 0.25], "size": [0.2, 0.2, 0.2]}]))),
]


def gen_warnings(rng, k):
    """Valid scenes where a user wants a word: a camera that sees no water or sits inside a
    solid, foam that can never be emitted, water removed where it overlaps a solid."""
    variant, expect, make = pick(rng, WARNINGS, k, "warnings")
    return scene_case("warnings", variant, expect, make())


ODD = [
    ("base", [], lambda: BASE_TEXT),
    ("rich", [], lambda: dump(rich_doc())),
    ("offset_domain", [], lambda: dump(edited(base_doc(), ("domain", {"lower": [-10, -10, -10], "upper": [-9.5, -9.5, -9.5], "resolution": 8}),
                                              ("fluid.blocks", [{"lower": [-10, -10, -10], "upper": [-9.5, -9.8, -9.5]}])))),
    ("flat_domain", [], lambda: dump(edited(base_doc(), ("domain", {"upper": [0.5, 0.06, 0.5], "resolution": 8}),
                                            ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [0.5, 0.03, 0.5]}])))),
    ("apic", [], lambda: dump(edited(base_doc(), ("fluid.transfer", "apic")))),
    ("pic_jacobi", [], lambda: dump(edited(base_doc(), ("fluid.transfer", "pic"), ("pressure.preconditioner", "jacobi")))),
    ("one_particle_per_cell", [], lambda: dump(edited(base_doc(), ("fluid.particles_per_cell", 1), ("fluid.flip_ratio", 0)))),
    ("screen_2x2", [], lambda: dump(edited(base_doc(), ("screen.resolution", [2, 2]), ("output.preview", True)))),
    ("filter_extremes", [], lambda: dump(edited(base_doc(), ("screen.filter", {"alpha": 0, "eta": 0, "max_size": 63}),
                                                ("denoiser.kind", "adaptive")))),
    ("max_seed_long_name", [], lambda: dump(edited(base_doc(), ("seed", 2**31 - 1), ("name", "N" * 100)))),
    ("every_step_maps_preview", [], lambda: dump(edited(base_doc(), ("foam.every_step", True), ("output.maps", True),
                                                       ("output.preview", True), ("denoiser.kind", "binomial")))),
    ("max_splat", [], lambda: dump(edited(base_doc(), ("screen.particle_radius", 0.5)))),
    ("cfl_max", [], lambda: dump(edited(base_doc(), ("time.cfl", 100)))),
    ("checkpoint_every_frame", ["--profile"], lambda: dump(edited(base_doc(), ("output.checkpoint_every", 1)))),
    ("unicode_paths", ["--out", "out é 水"], lambda: BASE_TEXT),
    ("no_usd", [], lambda: dump(edited(base_doc(), ("output.usd", False)))),
    ("nozzle_emitter", [], lambda: dump(edited(base_doc(), ("emitters", [{"shape": "nozzle", "center": [0.25, 0.45, 0.25], "radius": 0.03,
                                                                          "velocity": [0, -1, 0], "rate": 0.002}])))),
    ("mesh_cube", [], None),
    ("solid_through_wall", [], lambda: dump(edited(base_doc(), ("solids", [{"shape": "box", "center": [0.5, 0.3, 0.25], "size": [0.2, 0.1, 0.1]}])))),
]


def gen_odd(rng, k):
    """Valid scenes at the edges of what is allowed: they must simply run."""
    variant, args, make = pick(rng, ODD, k, "odd")
    files = {}
    expect = "clean" if variant == "solid_through_wall" else "run"
    if make is None:
        text, files = dump(_mesh_doc("cube.obj")), {"cube.obj": CUBE_OBJ}
    else:
        text = make()
    scene = "my scene é.yaml" if variant == "unicode_paths" else "scene.yaml"
    out = "out é 水" if variant == "unicode_paths" else "out"
    return scene_case("odd", variant, expect, text, args=args, files=files, scene=scene, out=out)
