"""Rigging operators: Auto-Rig (Pinocchio), Replace Weights, Compare with Blender.

Every operator works in three steps so a failure never leaves a half-written rig: *read* the
mesh (and armature) into arrays on the main thread, *compute* everything in pure numpy/scipy (in a
worker thread when run interactively, so the UI shows progress and Esc cancels), then *write* the
armature, vertex groups and modifier in one go. If anything fails before the write, the objects
are exactly as they were and the operator reports why.

The same steps are plain functions (:func:`auto_rig`, :func:`replace_weights`,
:func:`compare_with_blender`) that the ``kinect-mocap rig`` command calls.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty

from ..rig import attach as attach_mod
from ..rig.mesh import MeshError
from . import rig_io

RIG_PREFIX = "kinect_mocap_rig_"       # object custom properties with the last run's figures


class RigError(Exception):
    """A rigging request that cannot be carried out; the message says what and why."""


@dataclass
class Settings:
    c: float = attach_mod.DEFAULT_C
    prune: float = 0.01
    simplify_above: int = 300_000      # vertices beyond which attachment runs on a copy
    simplify_to: int = 60_000


@dataclass
class MeshInput:
    obj_name: str
    vertices: np.ndarray
    triangles: np.ndarray


@dataclass
class Result:
    joints: np.ndarray | None = None          # (15,3) world, from the embedding
    heads: np.ndarray | None = None           # (18,3) capture bones as embedded
    tails: np.ndarray | None = None
    bone_names: tuple = ()
    weights: dict = field(default_factory=dict)   # mesh name -> attach.Weights
    timings: dict = field(default_factory=dict)
    embedding_stats: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# embedding (rig/skeleton.py, written by the discretization/embedding work)
def _embedder():
    """``embed_skeleton`` from rig/embed.py or rig/skeleton.py, or the reason it is unavailable."""
    import importlib
    reasons = []
    for module in ("embed", "skeleton"):
        try:
            mod = importlib.import_module(f"{__package__.rsplit('.', 1)[0]}.rig.{module}")
        except ImportError as exc:
            reasons.append(f"rig.{module}: {exc}")
            continue
        fn = getattr(mod, "embed_skeleton", None)
        if fn is not None:
            return fn, None
        reasons.append(f"rig.{module} has no embed_skeleton")
    return None, "the skeleton embedding is not available (" + "; ".join(reasons) + ")"


def embedding_available() -> str | None:
    """None when the embedding can run, else why not."""
    return _embedder()[1]


def _embedded_bones(result):
    """(joints (15,3), heads (18,3), tails (18,3)) from whatever the embedding returned: its own bone
    segments when it has them (leaf tails at the head top, hand tips, toes), else the capture
    layout from the 15 joints."""
    joints_xyz = None
    for name in ("joints", "joint_positions", "positions"):
        value = getattr(result, name, None)
        if value is not None and np.ndim(value) == 2 and np.shape(value)[1] == 3 \
                and np.shape(value)[0] >= 15:
            joints_xyz = np.asarray(value, float)[:15]
            break
    if joints_xyz is None:
        raise RigError(f"the embedding returned {type(result).__name__} without joint positions")
    names, heads, tails = attach_mod.capture_bones(joints_xyz)
    for h_name, t_name in (("bone_heads", "bone_tails"), ("heads", "tails")):
        h, t = getattr(result, h_name, None), getattr(result, t_name, None)
        if h is not None and t is not None and np.shape(h) == (18, 3) and np.shape(t) == (18, 3):
            heads, tails = np.asarray(h, float), np.asarray(t, float)
            break
    return joints_xyz, heads, tails


def embed(vertices, triangles, progress=None, cancel=None):
    fn, why = _embedder()
    if why:
        raise RigError(why)
    import inspect
    params = inspect.signature(fn).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    kwargs = {}
    if "progress" in params or takes_any:
        kwargs["progress"] = progress
    if "cancel" in params or takes_any:
        kwargs["cancel"] = cancel
    if "up_axis" in params:
        # world coordinates of whatever the user imported: Y- or Z-up, facing any way
        kwargs.update(up_axis="auto", forward="auto")
    try:
        result = fn(vertices, triangles, **kwargs)
    except attach_mod.Cancelled:
        raise
    except ValueError as exc:   # the embedding's RigError/EmbeddingError/MeshError are ValueErrors
        if "cancel" in type(exc).__name__.lower():
            raise attach_mod.Cancelled(str(exc)) from exc
        raise RigError(f"skeleton embedding failed: {exc}") from exc
    stats = dict(getattr(result, "stats", {}) or {})
    return _embedded_bones(result), stats


# ----------------------------------------------------------------------------------------------
# read / compute / write
def read_mesh(obj) -> MeshInput:
    if obj is None or obj.type != 'MESH':
        raise RigError(f"{getattr(obj, 'name', 'nothing')!r} is not a mesh object")
    v, t = rig_io.mesh_arrays(obj, world=True)
    if len(v) == 0:
        raise RigError(f"mesh {obj.name!r} has no vertices")
    return MeshInput(obj.name, v, t)


def compute_weights(meshes, names, heads, tails, settings: Settings, progress, cancel, result):
    for k, m in enumerate(meshes):
        lo, hi = k / len(meshes), (k + 1) / len(meshes)
        t0 = time.perf_counter()
        try:
            w = attach_mod.attach(
                m.vertices, m.triangles, heads, tails, names, c=settings.c, prune=settings.prune,
                simplify_to=settings.simplify_to if len(m.vertices) > settings.simplify_above else None,
                progress=lambda f, msg: progress(lo + (hi - lo) * f, f"{m.obj_name}: {msg}"),
                cancel=cancel)
        except MeshError as exc:
            raise RigError(f"mesh {m.obj_name!r}: {exc}") from exc
        result.weights[m.obj_name] = w
        result.timings[f"attach {m.obj_name}"] = time.perf_counter() - t0
    if len(meshes) > 1:
        # eyes, buttons as objects of their own: small against the whole character, they follow
        # the skin they sit on (attach.SMALL_PIECE_MODES)
        new = attach_mod.reweight_small_pieces_across([(m.vertices, m.triangles) for m in meshes],
                                                      [result.weights[m.obj_name] for m in meshes], heads, tails)
        for m, w in zip(meshes, new):
            result.weights[m.obj_name] = w
    result.bone_names = tuple(names)


def compute_auto_rig(meshes, settings: Settings, progress, cancel) -> Result:
    result = Result()
    for m in meshes:
        try:
            attach_mod.check_mesh(m.vertices, m.triangles)
        except MeshError as exc:
            raise RigError(f"mesh {m.obj_name!r}: {exc}") from exc
    # every piece together: the embedding discretizes one repaired volume of the whole character
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    all_v = np.concatenate([m.vertices for m in meshes])
    all_t = np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)])
    t0 = time.perf_counter()
    (joints_xyz, heads, tails), stats = embed(
        all_v, all_t,
        progress=lambda f, msg: progress(0.6 * f, f"embedding: {msg}"), cancel=cancel)
    stats["mesh_objects"] = len(meshes)
    result.timings["embedding"] = time.perf_counter() - t0
    result.embedding_stats = stats
    result.joints = joints_xyz
    result.heads, result.tails = heads, tails
    names = tuple(attach_mod.capture_bones(joints_xyz)[0])
    compute_weights(meshes, names, heads, tails, settings,
                    lambda f, msg: progress(0.6 + 0.4 * f, msg), cancel, result)
    return result


def _store_figures(obj, figures: dict, prefix=RIG_PREFIX) -> None:
    for key, value in figures.items():
        if isinstance(value, (int, float, str)):
            obj[prefix + key] = value


def _check_unchanged(mesh_obj, w) -> None:
    if w.matrix.shape[0] != len(mesh_obj.data.vertices):
        raise RigError(f"mesh {mesh_obj.name!r} changed while its weights were computed "
                       f"({w.matrix.shape[0]} vertices then, {len(mesh_obj.data.vertices)} now); run again")


def write_all(weights: dict, arm_obj) -> None:
    """Every mesh's new groups are staged first, then swapped in and bound: a failure while staging
    leaves every mesh exactly as it was."""
    objs = {name: bpy.data.objects.get(name) for name in weights}
    for name, obj in objs.items():
        if obj is None:
            raise RigError(f"mesh {name!r} was removed while its weights were computed; run again")
        _check_unchanged(obj, weights[name])
    staged = {}
    try:
        for name, w in weights.items():
            staged[name] = rig_io.stage_weights(objs[name], w.names, w.matrix)
    except BaseException:
        for name, st in staged.items():
            rig_io.discard_weights(objs[name], st)
        raise
    for name, w in weights.items():
        obj = objs[name]
        rig_io.commit_weights(obj, staged[name])
        rig_io.bind(obj, arm_obj)
        _store_figures(obj, {
            "vertices": int(w.matrix.shape[0]), "bones": len(w.names),
            "seconds": float(w.stats.get("seconds", 0.0)),
            "islands": int(w.stats.get("islands", 0)),
            "islands_by_distance": int(w.stats.get("islands_without_visible_bone", 0)),
            "boundary_edges": int(w.stats.get("boundary_edges", 0)),
            "non_manifold_edges": int(w.stats.get("non_manifold_edges", 0)),
        })


def write_auto_rig(context, result: Result) -> bpy.types.Object:
    from .armature import build_armature
    for name, w in result.weights.items():
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise RigError(f"mesh {name!r} was removed while the rig was computed; run again")
        _check_unchanged(obj, w)
    fit = rig_io.capture_fit(result.joints, result.heads, result.tails)
    created = build_armature(fit, name="KinectMocapRig")
    try:
        write_all(result.weights, created)
    except BaseException:
        # never leave a half-written rig behind: the meshes were not touched, drop the armature
        data = created.data
        bpy.data.objects.remove(created, do_unlink=True)
        if data.users == 0:
            bpy.data.armatures.remove(data)
        raise
    if result.embedding_stats:
        _store_figures(created, result.embedding_stats, prefix="kinect_mocap_embed_")
        for name in result.weights:
            _store_figures(bpy.data.objects[name], {
                "embedding": str(result.embedding_stats.get("assessment_summary", "")),
                "doubtful": int(bool(result.embedding_stats.get("assessment_doubtful", False))),
                "doubts": str(result.embedding_stats.get("assessment_doubts", ""))})
    return created


def embedding_summary(result: Result) -> str:
    """One line on what the embedding did (pieces and joining, penalty and runner-up, symmetry)."""
    return str(result.embedding_stats.get("assessment_summary", ""))


def auto_rig(context, mesh_objs, settings: Settings | None = None, progress=None, cancel=None):
    """Embed the capture skeleton in the largest mesh, attach every mesh, build and bind the rig."""
    settings = settings or Settings()
    progress = progress or (lambda f, m: None)
    meshes = [read_mesh(o) for o in mesh_objs]
    result = compute_auto_rig(meshes, settings, progress, cancel)
    return write_auto_rig(context, result), result


def target_armature(mesh_obj, context=None):
    arm = rig_io.armature_of(mesh_obj)
    if arm is None and context is not None:
        arms = [o for o in context.selected_objects if o.type == 'ARMATURE']
        arm = arms[0] if len(arms) == 1 else None
    return arm


def replace_weights(mesh_objs, arm_obj, settings: Settings | None = None, progress=None, cancel=None):
    """Skin attachment only, onto ``arm_obj``'s deforming bones (bones and rest pose untouched)."""
    settings = settings or Settings()
    progress = progress or (lambda f, m: None)
    if arm_obj is None or arm_obj.type != 'ARMATURE':
        raise RigError("no armature to attach to: parent the mesh to one, give it an Armature "
                       "modifier, or select one with the mesh")
    try:
        names, heads, tails = rig_io.deform_bones(arm_obj)
    except ValueError as exc:
        raise RigError(str(exc)) from exc
    meshes = [read_mesh(o) for o in mesh_objs]
    result = Result()
    compute_weights(meshes, names, heads, tails, settings, progress, cancel, result)
    write_all(result.weights, arm_obj)
    return result


def compare_with_blender(context, mesh_obj, arm_obj, settings: Settings | None = None,
                         ours=None) -> dict:
    """Blender's Automatic Weights on a copy vs ours; the per-vertex difference goes on the mesh
    (colour attribute and vertex group), the figures on the object and in the returned dict."""
    settings = settings or Settings()
    if arm_obj is None:
        raise RigError(f"mesh {mesh_obj.name!r} has no armature to compare weights on")
    names, heads, tails = rig_io.deform_bones(arm_obj)
    if ours is None:
        m = read_mesh(mesh_obj)
        res = Result()
        compute_weights([m], names, heads, tails, settings, lambda f, s: None, None, res)
        ours = res.weights[mesh_obj.name]
    theirs, blender_s, error = rig_io.blender_auto_weights(mesh_obj, arm_obj, list(ours.names))
    mine = ours.dense()
    s_t = theirs.sum(1, keepdims=True)
    theirs_n = np.divide(theirs, s_t, out=np.zeros_like(theirs), where=s_t > 0)
    diff = 0.5 * np.abs(mine - theirs_n).sum(1)              # 0 = same, 1 = disjoint
    unweighted = s_t[:, 0] <= 0
    diff[unweighted] = 1.0
    rig_io.write_difference(mesh_obj, diff)
    ours_s = float(ours.stats.get("seconds", float("nan")))
    figures = {
        "ours_seconds": ours_s,
        "blender_seconds": float(blender_s),
        "time_ratio": ours_s / blender_s if blender_s > 0 else float("nan"),
        "mean_difference": float(diff.mean()),
        "dominant_agreement": float((mine.argmax(1) == np.where(unweighted, -1, theirs.argmax(1))).mean()),
        "blender_unweighted": int(unweighted.sum()),
        "ours_unweighted": int((mine.sum(1) <= 0).sum()),
        "blender_error": error or "",
    }
    _store_figures(mesh_obj, figures, prefix=rig_io.COMPARE_PREFIX)
    return figures


# ----------------------------------------------------------------------------------------------
# operators
class _Worker:
    """Runs ``fn(progress, cancel)`` in a thread; the modal operator polls it."""

    def __init__(self, fn):
        self.fraction = 0.0
        self.message = "starting"
        self.cancelled = False
        self.result = None
        self.error = None
        self.thread = threading.Thread(target=self._run, args=(fn,), daemon=True)
        self.thread.start()

    def _run(self, fn):
        try:
            self.result = fn(self._progress, lambda: self.cancelled)
        except BaseException as exc:   # handed to the main thread, reported there
            self.error = exc

    def _progress(self, fraction, message):
        self.fraction, self.message = float(fraction), str(message)

    @property
    def done(self):
        return not self.thread.is_alive()


class _RigOperator:
    bl_options = {'REGISTER', 'UNDO'}

    c: FloatProperty(name="Heat sharpness c", default=attach_mod.DEFAULT_C, min=0.05, max=50.0,
                     description="c in H = c/d²: larger gives sharper transitions between bones")
    prune: FloatProperty(name="Prune below", default=0.01, min=0.0, max=0.2,
                         description="weights below this are dropped and the rest renormalised")
    simplify_above: IntProperty(name="Simplify above", default=300_000, min=1000,
                                description="attach on a simplified copy beyond this many vertices")

    def settings(self) -> Settings:
        return Settings(c=self.c, prune=self.prune, simplify_above=self.simplify_above)

    # subclasses: prepare(context) -> (compute(progress, cancel) -> payload), finish(context, payload)
    def execute(self, context):
        try:
            compute = self.prepare(context)
            payload = compute(lambda f, m: None, lambda: False)
            self.finish(context, payload)
        except (RigError, attach_mod.Cancelled) as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}

    def invoke(self, context, event):
        if context.window is None or bpy.app.background:
            return self.execute(context)
        try:
            compute = self.prepare(context)
        except RigError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self._worker = _Worker(compute)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)

    def modal(self, context, event):
        worker = self._worker
        if event.type == 'ESC':
            worker.cancelled = True
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}       # the viewport stays usable while the worker computes
        context.window_manager.progress_update(100 * worker.fraction)
        context.workspace.status_text_set(f"{self.bl_label}: {worker.message} (Esc to cancel)")
        if not worker.done:
            return {'RUNNING_MODAL'}
        self._end(context)
        if worker.error is not None:
            self.report({'WARNING' if isinstance(worker.error, attach_mod.Cancelled) else 'ERROR'},
                        str(worker.error))
            return {'CANCELLED'}
        try:
            self.finish(context, worker.result)
        except RigError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}


def _active_mesh(context):
    obj = context.active_object
    return obj if obj is not None and obj.type == 'MESH' else None


class KINECT_MOCAP_OT_auto_rig(_RigOperator, bpy.types.Operator):
    """Embed the 15-joint capture skeleton in the selected mesh (Pinocchio), then build the
    armature, vertex groups and Armature modifier"""
    bl_idname = "kinect_mocap.auto_rig"
    bl_label = "Auto-Rig (Pinocchio)"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _active_mesh(context) is not None and context.mode == 'OBJECT'

    def prepare(self, context):
        obj = _active_mesh(context)
        # the active mesh and the other selected meshes: a character's pieces rig together
        others = [o for o in context.selected_objects if o.type == 'MESH' and o is not obj
                  and len(o.data.vertices)]
        meshes = [read_mesh(obj)] + [read_mesh(o) for o in others]
        settings = self.settings()
        why = embedding_available()
        if why:
            raise RigError(f"cannot auto-rig: {why}; use Replace Weights with an existing armature")
        return lambda progress, cancel: compute_auto_rig(meshes, settings, progress, cancel)

    def finish(self, context, result):
        arm = write_auto_rig(context, result)
        w = next(iter(result.weights.values()))
        doubtful = bool(result.embedding_stats.get("assessment_doubtful", False))
        self.report({'WARNING' if doubtful else 'INFO'},
                    f"rigged {len(result.weights)} mesh(es) with {arm.name!r}: "
                    f"{w.matrix.shape[0]} vertices, {sum(result.timings.values()):.2f} s; "
                    f"{embedding_summary(result)}")


def _mesh_armature_bones(context, no_armature: str):
    """The active mesh, the armature it deforms with, and that armature's deform bones (names,
    heads, tails): what Replace Weights and Compare both start from."""
    obj = _active_mesh(context)
    arm = target_armature(obj, context)
    if arm is None:
        raise RigError(f"mesh {obj.name!r} {no_armature}")
    try:
        return obj, arm, rig_io.deform_bones(arm)
    except ValueError as exc:
        raise RigError(str(exc)) from exc


class _OnRiggedMesh(_RigOperator):
    """Operators that start from the active mesh and the armature deforming it."""

    @classmethod
    def poll(cls, context):
        obj = _active_mesh(context)
        return obj is not None and context.mode == 'OBJECT' and target_armature(obj, context) is not None


class KINECT_MOCAP_OT_replace_weights(_OnRiggedMesh, bpy.types.Operator):
    """Replace the mesh's weights by heat-equilibrium skinning on its armature (bones, names and
    rest pose kept)"""
    bl_idname = "kinect_mocap.replace_weights"
    bl_label = "Replace Weights"
    bl_options = {'REGISTER', 'UNDO'}

    def prepare(self, context):
        obj, arm, (names, heads, tails) = _mesh_armature_bones(
            context, "has no armature: auto-rig it or select an armature")
        # the active mesh and the other selected meshes: a character's pieces rig together
        others = [o for o in context.selected_objects if o.type == 'MESH' and o is not obj
                  and len(o.data.vertices)]
        meshes = [read_mesh(obj)] + [read_mesh(o) for o in others]
        settings = self.settings()
        arm_name = arm.name

        def compute(progress, cancel):
            result = Result()
            compute_weights(meshes, names, heads, tails, settings, progress, cancel, result)
            return arm_name, result
        return compute

    def finish(self, context, payload):
        arm_name, result = payload
        arm = bpy.data.objects.get(arm_name)
        if arm is None:
            raise RigError(f"armature {arm_name!r} was removed while the weights were computed")
        write_all(result.weights, arm)
        w = next(iter(result.weights.values()))
        self.report({'INFO'}, f"weights replaced on {len(w.names)} bones in {w.stats['seconds']:.2f} s")


class KINECT_MOCAP_OT_compare_weights(_OnRiggedMesh, bpy.types.Operator):
    """Compute Blender's Automatic Weights on a copy and show where they differ from ours
    (colour attribute and 'weight difference' vertex group)"""
    bl_idname = "kinect_mocap.compare_weights"
    bl_label = "Compare with Blender"
    bl_options = {'REGISTER', 'UNDO'}

    def prepare(self, context):
        obj, arm, (names, heads, tails) = _mesh_armature_bones(context, "has no armature to compare on")
        # the active mesh and the other selected meshes: a character's pieces rig together
        others = [o for o in context.selected_objects if o.type == 'MESH' and o is not obj
                  and len(o.data.vertices)]
        meshes = [read_mesh(obj)] + [read_mesh(o) for o in others]
        settings = self.settings()
        obj_name, arm_name = obj.name, arm.name

        def compute(progress, cancel):
            result = Result()
            compute_weights(meshes, names, heads, tails, settings, progress, cancel, result)
            return obj_name, arm_name, result
        return compute

    def finish(self, context, payload):
        obj_name, arm_name, result = payload
        obj, arm = bpy.data.objects[obj_name], bpy.data.objects[arm_name]
        figures = compare_with_blender(context, obj, arm, ours=result.weights[obj_name])
        msg = (f"ours {figures['ours_seconds']:.2f} s, Blender {figures['blender_seconds']:.2f} s; "
               f"mean difference {figures['mean_difference']:.3f}, same dominant bone on "
               f"{100 * figures['dominant_agreement']:.1f}% of vertices")
        if figures["blender_unweighted"]:
            msg += f"; Blender left {figures['blender_unweighted']} vertices unweighted"
        if figures["blender_error"]:
            msg += f"; Blender: {figures['blender_error']}"
        self.report({'INFO'}, msg)


class KINECT_MOCAP_OT_show_weight_difference(bpy.types.Operator):
    """Toggle the viewport between the weight-difference colours (red = differs from Blender's
    Automatic Weights) and the usual material colours"""
    bl_idname = "kinect_mocap.show_weight_difference"
    bl_label = "Toggle Difference Colours"

    @classmethod
    def poll(cls, context):
        obj = _active_mesh(context)
        return obj is not None and obj.data.color_attributes.get(rig_io.DIFF_ATTRIBUTE) is not None

    def execute(self, context):
        obj = _active_mesh(context)
        attrs = obj.data.color_attributes
        attrs.active_color = attrs[rig_io.DIFF_ATTRIBUTE]
        spaces = [a.spaces.active for a in (context.screen.areas if context.screen else ())
                  if a.type == 'VIEW_3D']
        showing = any(sp.shading.color_type == 'VERTEX' for sp in spaces)
        for sp in spaces:
            sp.shading.color_type = 'MATERIAL' if showing else 'VERTEX'
        return {'FINISHED'}


CLASSES = (KINECT_MOCAP_OT_auto_rig, KINECT_MOCAP_OT_replace_weights, KINECT_MOCAP_OT_compare_weights,
           KINECT_MOCAP_OT_show_weight_difference)


def draw_panel(layout, context):
    obj = context.active_object
    col = layout.column(align=True)
    col.operator(KINECT_MOCAP_OT_auto_rig.bl_idname, icon='ARMATURE_DATA')
    col.operator(KINECT_MOCAP_OT_replace_weights.bl_idname, icon='GROUP_VERTEX')
    col.operator(KINECT_MOCAP_OT_compare_weights.bl_idname, icon='MOD_VERTEX_WEIGHT')
    if obj is None or obj.type != 'MESH':
        layout.label(text="Select a character mesh", icon='INFO')
        return
    if RIG_PREFIX + "seconds" in obj:
        box = layout.box()
        box.label(text=f"Skin: {obj[RIG_PREFIX + 'vertices']} vertices, {obj[RIG_PREFIX + 'bones']} bones, "
                       f"{obj[RIG_PREFIX + 'seconds']:.2f} s")
        if obj.get(RIG_PREFIX + "doubtful"):
            box.label(text="Embedding doubtful: " + str(obj.get(RIG_PREFIX + "doubts", "")), icon='ERROR')
        elif obj.get(RIG_PREFIX + "embedding"):
            box.label(text="Embedding looks sound", icon='CHECKMARK')
        if obj.get(RIG_PREFIX + "islands_by_distance"):
            box.label(text=f"{obj[RIG_PREFIX + 'islands_by_distance']} island(s) weighted by distance",
                      icon='INFO')
    if rig_io.COMPARE_PREFIX + "mean_difference" in obj:
        p = rig_io.COMPARE_PREFIX
        box = layout.box()
        box.label(text="Compared with Blender's Automatic Weights")
        box.label(text=f"Time: ours {obj[p + 'ours_seconds']:.2f} s, Blender {obj[p + 'blender_seconds']:.2f} s")
        box.label(text=f"Mean difference {obj[p + 'mean_difference']:.3f}, "
                       f"same dominant bone {100 * obj[p + 'dominant_agreement']:.1f}%")
        if obj[p + "blender_unweighted"]:
            box.label(text=f"Blender left {obj[p + 'blender_unweighted']} vertices unweighted",
                      icon='ERROR')
        if obj[p + "blender_error"]:
            box.label(text=obj[p + "blender_error"], icon='ERROR')
        box.operator(KINECT_MOCAP_OT_show_weight_difference.bl_idname, icon='SHADING_TEXTURE')
        if obj.vertex_groups.get(rig_io.DIFF_GROUP) is not None:
            box.label(text=f"or Weight Paint the '{rig_io.DIFF_GROUP}' group")
