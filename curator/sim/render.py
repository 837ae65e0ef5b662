"""Headless renderer: moderngl on EGL (Mesa llvmpipe on CPU, the GPU driver where there is one).

One draw per view into its own tile of a shared framebuffer with three colour attachments
(RGB, z-depth in metres, instance id); one readback per attachment serves the whole batch. The
projection writes image row 0 to framebuffer row 0, so no flip is needed after reading.

torch and torchvision are imported *before* any EGL context exists: importing torchvision after
a llvmpipe context is created segfaults (both bundle LLVM). Keep these imports first.
"""

from __future__ import annotations

import torch  # noqa: F401  (must precede the EGL context, see the module docstring)
import torchvision  # noqa: F401

import math
import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import moderngl
import numpy as np

from curator.geometry import Intrinsics
from curator.sim.scene import Scene
from curator.sim.patterns import pattern_array
from curator.sim.shaders import FRAGMENT, VERTEX
from curator.sim.visibility import boxes_in_frustum, visible_rooms

EGL_PACKAGES = "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri"
NEAR, FAR = 0.05, 60.0
_VERTEX_DTYPE = np.dtype([("f", np.float32, 16), ("i", np.int32)])
_CONTEXT: moderngl.Context | None = None


class RenderError(RuntimeError):
    """OpenGL could not be started or used."""


def llvmpipe_threads() -> int:
    """Rasteriser threads for Mesa's software renderer (llvmpipe): twice the cores.

    llvmpipe starts one thread per core by default; the exploration loop shares those cores with
    torch, and with twice as many the full loop (8 envs, 128x128, detector in it) ran at 106.8
    steps/s on average over four alternating runs against 99.2 with one per core (best runs:
    114.4 against 104.2; 2-core AMD EPYC family 25 model 1, fp32). ``LP_NUM_THREADS`` set by the
    user wins.
    """
    return 2 * (os.cpu_count() or 1)


def gl_context() -> moderngl.Context:
    """The process-wide EGL context (created on first use)."""
    global _CONTEXT
    if _CONTEXT is None:
        os.environ.setdefault("LP_NUM_THREADS", str(llvmpipe_threads()))  # read when Mesa starts
        try:
            _CONTEXT = moderngl.create_context(standalone=True, backend="egl")
        except Exception as e:  # noqa: BLE001 - any failure here means "no EGL"
            raise RenderError(
                f"could not create a headless OpenGL context through EGL ({e}). curator renders with "
                f"Mesa's EGL; on Debian/Ubuntu install it with: {EGL_PACKAGES}"
            ) from e
    return _CONTEXT


def projection(K: Intrinsics, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """OpenCV camera -> GL clip space, with image row v landing on framebuffer row v.

    u = fx x / z + cx and v = fy y / z + cy (pixel centres at +0.5) map to NDC 2u/W - 1, 2v/H - 1.
    """
    W, H = K.width, K.height
    P = np.zeros((4, 4))
    P[0, 0] = 2 * K.fx / W
    P[0, 2] = 2 * K.cx / W - 1
    P[1, 1] = 2 * K.fy / H
    P[1, 2] = 2 * K.cy / H - 1
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


_MAX_COMMANDS = 4096
_COMMAND_BYTES = 20  # moderngl's indirect stride: count, instances, first, base instance (+1 pad)


def _draw_commands(scene: Scene, T: np.ndarray, K: Intrinsics) -> np.ndarray | None:
    """Indirect draw commands for the parts of ``scene`` this camera may see (None: draw all).

    Rooms come from portal culling (nearest first, so near surfaces occlude far ones early),
    objects within them from frustum culling; adjacent ranges are merged.
    """
    if not len(scene.parts):
        return None
    rooms = visible_rooms(scene, T, K)
    keep = boxes_in_frustum(scene.part_boxes, T, K)
    if rooms is not None:
        rank = np.full(len(scene.chunks), -1)
        rank[rooms] = np.arange(len(rooms))
        r = rank[scene.part_room]
        keep &= r >= 0
        order = np.lexsort((scene.parts[:, 0], r))
        order = order[keep[order]]
    else:
        order = np.nonzero(keep)[0]
    ranges = scene.parts[order]
    if len(ranges) > 1:  # merge ranges that follow each other in the vertex buffer
        starts = np.r_[True, ranges[1:, 0] != ranges[:-1, 0] + ranges[:-1, 1]]
        group = np.cumsum(starts) - 1
        firsts = ranges[starts, 0]
        counts = np.bincount(group, weights=ranges[:, 1]).astype(np.int64)
        ranges = np.stack([firsts, counts], axis=1)
    if len(ranges) > _MAX_COMMANDS:
        return None
    cmd = np.zeros((len(ranges), 5), np.uint32)
    cmd[:, 0], cmd[:, 1], cmd[:, 2] = ranges[:, 1], 1, ranges[:, 0]
    return cmd


@dataclass
class RenderBatch:
    rgb: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray  # (N, H, W) float32 z-depth, metres; 0 where nothing was hit
    ids: np.ndarray  # (N, H, W) int32 instance ids, 0 = structure / background


@dataclass
class _Gpu:
    vao: moderngl.VertexArray
    vbo: moderngl.Buffer
    maps: moderngl.Texture
    uniforms: dict[str, bytes]
    vertices: int

    def release(self) -> None:
        self.vao.release()
        self.vbo.release()
        self.maps.release()


class Renderer:
    """Renders batches of views (scene, camera pose) at one resolution.

    ``max_batch`` views share one tiled framebuffer; ``render`` splits longer lists into chunks.
    Scenes are uploaded once and cached by ``Scene.key`` (least recently used are dropped).
    """

    def __init__(self, width: int, height: int, max_batch: int = 16, cache_size: int = 64):
        if not (8 <= width <= 4096 and 8 <= height <= 4096):
            raise ValueError(f"resolution {width}x{height} out of range")
        self.ctx = gl_context()
        self.width, self.height = width, height
        self.max_batch = max_batch
        self.cols = max(1, min(max_batch, int(math.ceil(math.sqrt(max_batch))), 16384 // width))
        self.rows = int(math.ceil(max_batch / self.cols))
        if self.rows * height > 16384:
            raise ValueError("batch too large for one framebuffer; lower max_batch")
        size = (self.cols * width, self.rows * height)
        ctx = self.ctx
        self._color = ctx.renderbuffer(size, components=4)
        self._depthz = ctx.renderbuffer(size, components=1, dtype="f4")
        self._ids = ctx.renderbuffer(size, components=1, dtype="i4")
        self._zbuf = ctx.depth_renderbuffer(size)
        self.fbo = ctx.framebuffer(color_attachments=[self._color, self._depthz, self._ids], depth_attachment=self._zbuf)
        self.prog = ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
        self._u = {name: self.prog[name] for name in self.prog if isinstance(self.prog[name], moderngl.Uniform)}
        pats = pattern_array()
        self._patterns = ctx.texture_array((pats.shape[2], pats.shape[1], pats.shape[0]), 4, pats.tobytes())
        self._patterns.build_mipmaps()
        self._patterns.filter = (moderngl.LINEAR_MIPMAP_NEAREST, moderngl.LINEAR)
        self._set("u_patterns", 1)
        self._set("u_maps", 0)
        self._indirect = ctx.buffer(reserve=_MAX_COMMANDS * _COMMAND_BYTES)  # multi-draw commands of one view
        self._multi_draw = ctx.version_code >= 430  # glMultiDrawArraysIndirect is core in 4.3
        self._cache: OrderedDict[str, _Gpu] = OrderedDict()
        self.cache_size = cache_size

    # --- scenes ---
    def _gpu(self, scene: Scene) -> _Gpu:
        g = self._cache.get(scene.key)
        if g is not None:
            self._cache.move_to_end(scene.key)
            return g
        m = scene.mesh
        data = np.empty(len(m.positions), _VERTEX_DTYPE)
        data["f"] = np.concatenate([m.positions, m.normals, m.attrs], axis=1)
        data["i"] = m.ids
        vbo = self.ctx.buffer(data.tobytes())
        vao = self.ctx.vertex_array(
            self.prog, [(vbo, "3f 3f 3f 3f 4f 1i", "in_pos", "in_nrm", "in_ca", "in_cb", "in_tex", "in_id")], skip_errors=True
        )
        maps = np.ascontiguousarray(np.stack([scene.room_map, scene.shade_map], axis=-1).astype(np.float32))
        tex = self.ctx.texture((maps.shape[1], maps.shape[0]), 2, maps.tobytes(), dtype="f4")
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        tex.repeat_x = tex.repeat_y = False
        amb, lpos, lcol = scene.light_arrays()
        uniforms = {
            "u_ambient": amb.tobytes(),
            "u_light_pos": lpos.tobytes(),
            "u_light_col": lcol.tobytes(),
            "u_map": np.array([scene.map_origin[0], scene.map_origin[1], 1.0 / scene.map_cell, 0.0], np.float32).tobytes(),
        }
        g = _Gpu(vao, vbo, tex, uniforms, len(m.positions))
        self._cache[scene.key] = g
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)[1].release()
        return g

    def forget(self, key: str) -> None:
        """Drop a scene's uploaded geometry (e.g. after regenerating it)."""
        g = self._cache.pop(key, None)
        if g is not None:
            g.release()

    # --- rendering ---
    def render(
        self,
        scenes: Sequence[Scene],
        poses: Sequence[np.ndarray],
        K: Intrinsics,
        sensor_noise: float = 0.0,
        noise_seeds: Sequence[float] | None = None,
        vignetting: float = 0.0,
    ) -> RenderBatch:
        """Render view k = (scenes[k], poses[k]) for all k; poses are 4x4 camera-to-world.

        ``sensor_noise``: amplitude of per-pixel RGB noise (deterministic given ``noise_seeds``);
        ``vignetting``: darkening of the image corners (0 = none, 0.2 = a cheap webcam).
        """
        if len(scenes) != len(poses):
            raise ValueError("need one pose per scene")
        if (K.width, K.height) != (self.width, self.height):
            raise ValueError(f"intrinsics are for {K.width}x{K.height}, renderer is {self.width}x{self.height}")
        outs = []
        for s in range(0, len(scenes), self.max_batch):
            seeds = None if noise_seeds is None else noise_seeds[s : s + self.max_batch]
            outs.append(self._render_chunk(scenes[s : s + self.max_batch], poses[s : s + self.max_batch], K, sensor_noise, seeds, vignetting))
        if len(outs) == 1:
            return outs[0]
        return RenderBatch(*(np.concatenate([getattr(o, f) for o in outs]) for f in ("rgb", "depth", "ids")))

    def _render_chunk(
        self, scenes: Sequence[Scene], poses: Sequence[np.ndarray], K: Intrinsics, sensor_noise: float, seeds: Sequence[float] | None, vignetting: float
    ) -> RenderBatch:
        ctx = self.ctx
        n = len(scenes)
        W, H = self.width, self.height
        rows_used = int(math.ceil(n / self.cols))
        P = projection(K)
        self.fbo.use()
        self._patterns.use(1)
        ctx.viewport = (0, 0, self.cols * W, self.rows * H)
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.front_face = "cw"  # the row flip in the projection mirrors the winding
        current = None
        for k, (scene, T) in enumerate(zip(scenes, poses)):
            g = self._gpu(scene)
            if current is not g:
                for name, data in g.uniforms.items():
                    u = self._u.get(name)
                    if u is not None:  # arrays the compiler trimmed take a prefix
                        u.write(data[: u.array_length * u.dimension * 4])
                g.maps.use(0)
                current = g
            T = np.asarray(T, np.float64)
            V = np.eye(4)  # world -> camera: the rigid inverse
            V[:3, :3] = T[:3, :3].T
            V[:3, 3] = -T[:3, :3].T @ T[:3, 3]
            self._u["u_viewproj"].write((P @ V).T.astype(np.float32).tobytes())
            self._u["u_view"].write(V.T.astype(np.float32).tobytes())
            seed = 0.0 if seeds is None else float(seeds[k]) % 1000.0
            x0, y0 = (k % self.cols) * W, (k // self.cols) * H
            self._set("u_cam", tuple(float(v) for v in T[:3, 3]))
            self._set("u_post", (float(scene.exposure), float(sensor_noise), seed, float(vignetting) / 2))
            self._set("u_tile", (float(x0), float(y0), 2.0 / W, 2.0 / H))
            ctx.viewport = (x0, y0, W, H)
            commands = _draw_commands(scene, T, K)
            if commands is None:
                g.vao.render(moderngl.TRIANGLES, vertices=g.vertices)
            elif self._multi_draw and len(commands):
                self._indirect.write(commands.tobytes())
                g.vao.render_indirect(self._indirect, moderngl.TRIANGLES, count=len(commands))
            else:  # OpenGL < 4.3: one draw per range
                for count, _, first, _, _ in commands.tolist():
                    g.vao.render(moderngl.TRIANGLES, vertices=count, first=first)
        vp = (0, 0, self.cols * W, rows_used * H)
        rgb = np.frombuffer(self.fbo.read(viewport=vp, components=3, attachment=0, alignment=1), np.uint8)
        depth = np.frombuffer(self.fbo.read(viewport=vp, components=1, attachment=1, dtype="f4", alignment=1), np.float32)
        ids = np.frombuffer(self.fbo.read(viewport=vp, components=1, attachment=2, dtype="i4", alignment=1), np.int32)

        def tiles(a: np.ndarray, c: int) -> np.ndarray:
            a = a.reshape(rows_used, H, self.cols, W, c).transpose(0, 2, 1, 3, 4).reshape(rows_used * self.cols, H, W, c)
            return np.ascontiguousarray(a[:n])

        return RenderBatch(tiles(rgb, 3), tiles(depth, 1)[..., 0], tiles(ids, 1)[..., 0])

    def _set(self, name: str, value: tuple) -> None:
        u = self._u.get(name)
        if u is not None:  # the GLSL compiler drops unused uniforms
            u.value = value

    def release(self) -> None:
        for g in self._cache.values():
            g.release()
        self._cache.clear()
        for obj in (self.fbo, self._color, self._depthz, self._ids, self._zbuf, self.prog, self._patterns, self._indirect):
            obj.release()


_SHARED: OrderedDict[tuple[int, int, int], Renderer] = OrderedDict()


def shared_renderer(width: int, height: int, max_batch: int = 16) -> Renderer:
    """A process-wide renderer per (resolution, batch size): shaders compile once per process."""
    key = (width, height, max_batch)
    r = _SHARED.get(key)
    if r is None:
        r = _SHARED[key] = Renderer(width, height, max_batch)
        while len(_SHARED) > 4:
            _SHARED.popitem(last=False)[1].release()
    _SHARED.move_to_end(key)
    return r
