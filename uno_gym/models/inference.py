"""Inference copies of the trained networks: batch norm folded into the convolutions, no dropout, no checks.

``inference_copy(model)`` turns a SegNet, TempNet, FuseNet or SSMA (eval mode) into a module with the same
function and the same weights, computed with fewer operations: every ``conv → BN`` pair becomes one
convolution (``w' = w·γ/σ``, ``b' = (b − μ)·γ/σ + β``), dropout (identity in eval mode) is gone, and the
forward is a flat sequence of tensor ops, traceable for ONNX export. Outputs equal the eval-mode model's
up to float rounding (the folding reorders a multiply-add).

Architectures are unchanged: the copy reads its layers from the trained model and runs the same graph
(SegNet max-pool switches and unpooling, FuseNet's depth-into-RGB sums, SSMA's gated fusion blocks and
bilinear decoder).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_weights

from .blocks import ConvBNReLU, DecoderBlock, EncoderBlock, SSMABlock, check_channels, check_divisible
from .config import DEPTH_CHANNELS, RGB_CHANNELS
from .fusenet import FuseNet
from .segnet import SegNet
from .ssma import SSMA
from .switches import pool_switches, unpool_switches
from .tempnet import TempNet


def fold_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d | None = None) -> nn.Conv2d:
    """A new convolution computing ``bn(conv(x))`` (eval-mode batch norm), or a detached copy of ``conv``."""
    out = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                    conv.dilation, conv.groups, bias=True)
    w, b = conv.weight.detach(), None if conv.bias is None else conv.bias.detach()
    if bn is not None:
        w, b = fuse_conv_bn_weights(w, b, bn.running_mean, bn.running_var, bn.eps, bn.weight, bn.bias)
    elif b is None:
        b = torch.zeros(conv.out_channels, dtype=w.dtype, device=w.device)
    with torch.no_grad():
        out.weight.copy_(w)
        out.bias.copy_(b)
    return out.eval().requires_grad_(False)


def _convs(stack: nn.Sequential) -> nn.ModuleList:
    """A conv stack of ConvBNReLU units -> folded convolutions (each followed by ReLU in ``_relu_stack``)."""
    units = list(stack)
    if not all(isinstance(u, ConvBNReLU) for u in units):
        raise TypeError(f"expected a stack of ConvBNReLU units, got {[type(u).__name__ for u in units]}")
    return nn.ModuleList(fold_conv_bn(u[0], u[1]) for u in units)


def _relu_stack(convs: nn.ModuleList, x: torch.Tensor) -> torch.Tensor:
    for conv in convs:
        x = torch.relu_(conv(x))
    return x


def pool2x2(x: torch.Tensor, tolerance: tuple[float, float] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """2x2 max-pooling with the training models' switches (``switches.pool_switches``, the network's own
    tolerance), for ``unpool2x2``."""
    return pool_switches(x, tolerance)


def unpool2x2(x: torch.Tensor, switches: torch.Tensor) -> torch.Tensor:
    """2x2 max-unpooling with ``pool2x2``'s switches (nearest upsampling times the weights; ONNX: Resize, Mul)."""
    return unpool_switches(x, switches)


class _Encoder(nn.Module):
    def __init__(self, block: EncoderBlock) -> None:
        super().__init__()
        self.convs = _convs(block.convs)
        self.tie_tolerance = block.tie_tolerance

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return pool2x2(_relu_stack(self.convs, x), self.tie_tolerance)


class _Decoder(nn.Module):
    def __init__(self, block: DecoderBlock) -> None:
        super().__init__()
        self.convs = _convs(block.convs)

    def forward(self, x: torch.Tensor, switches: torch.Tensor) -> torch.Tensor:
        return _relu_stack(self.convs, unpool2x2(x, switches))


class SegNetInference(nn.Module):
    """SegNet in eval mode, batch norm folded: ``forward(x) -> logits``."""

    def __init__(self, model: SegNet) -> None:
        super().__init__()
        self.in_channels, self.num_classes, self.depth = model.in_channels, model.num_classes, model.depth
        self.encoders = nn.ModuleList(_Encoder(e) for e in model.encoders)
        self.decoders = nn.ModuleList(_Decoder(d) for d in model.decoders)
        self.classifier = fold_conv_bn(model.classifier)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        stack = []
        for enc in self.encoders:
            x, idx = enc(x)
            stack.append(idx)
        for dec in self.decoders:
            x = dec(x, stack.pop())
        return self.classifier(x)


class TempNetInference(nn.Module):
    """TempNet, batch norm folded: ``forward(x) -> t (B, 1, H, W)``; ``image_mean(x)`` -> its per-image mean."""

    def __init__(self, model: TempNet) -> None:
        super().__init__()
        self.in_channels, self.floor = model.in_channels, model.floor
        self.down1, self.down2 = _Encoder(model.down1), _Encoder(model.down2)
        self.up2, self.up1 = _Decoder(model.up2), _Decoder(model.up1)
        self.head = fold_conv_bn(model.head)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x, i1 = self.down1(x)
        x, i2 = self.down2(x)
        x = self.up1(self.up2(x, i2), i1)
        return torch.relu_(self.head(x)) + self.floor

    def image_mean(self, x: torch.Tensor) -> torch.Tensor:
        """``uncertainty.image_mean(self(x))``: per-image mean temperature ``(B,)``."""
        return self(x).mean(dim=(1, 2, 3))


class FuseNetInference(nn.Module):
    """FuseNet in eval mode, batch norm folded: ``forward(rgb, depth) -> logits``."""

    def __init__(self, model: FuseNet) -> None:
        super().__init__()
        self.rgb_channels, self.depth_channels, self.depth = model.rgb_channels, model.depth_channels, model.depth
        self.rgb_enc = nn.ModuleList(_convs(s) for s in model.rgb_enc)
        self.depth_enc = nn.ModuleList(_convs(s) for s in model.depth_enc)
        self.decoders = nn.ModuleList(_Decoder(d) for d in model.decoders)
        self.classifier = fold_conv_bn(model.classifier)
        self.tie_tolerance = model.tie_tolerance

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        x, d = rgb, depth
        stack = []
        for i, (enc_rgb, enc_d) in enumerate(zip(self.rgb_enc, self.depth_enc)):
            fd = _relu_stack(enc_d, d)
            x, idx = pool2x2(_relu_stack(enc_rgb, x) + fd, self.tie_tolerance)
            stack.append(idx)
            if i < self.depth - 1:
                d = F.max_pool2d(fd, 2, 2)
        for dec in self.decoders:
            x = dec(x, stack.pop())
        return self.classifier(x)


class _SSMABlock(nn.Module):
    def __init__(self, block: SSMABlock) -> None:
        super().__init__()
        self.gate1, self.gate2 = fold_conv_bn(block.gate[0]), fold_conv_bn(block.gate[2])
        self.reduce = fold_conv_bn(block.reduce[0], block.reduce[1])

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        x = torch.cat([a, b], dim=1)
        gate = torch.sigmoid(self.gate2(torch.relu_(self.gate1(x))))
        return self.reduce(x * gate)


class SSMAInference(nn.Module):
    """SSMA in eval mode, batch norm folded: ``forward(rgb, depth) -> logits``."""

    def __init__(self, model: SSMA) -> None:
        super().__init__()
        self.rgb_channels, self.depth_channels, self.depth = model.rgb_channels, model.depth_channels, model.depth
        self.rgb_enc = nn.ModuleList(_convs(s) for s in model.rgb_enc)
        self.depth_enc = nn.ModuleList(_convs(s) for s in model.depth_enc)
        self.skip_fusion = nn.ModuleList(_SSMABlock(b) for b in model.skip_fusion)
        self.bottleneck_fusion = _SSMABlock(model.bottleneck_fusion)
        self.decoders = nn.ModuleList(_convs(s) for s in model.decoders)
        self.classifier = fold_conv_bn(model.classifier)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        x, d = rgb, depth
        skips = []
        for enc_rgb, enc_d, fuse in zip(self.rgb_enc, self.depth_enc, self.skip_fusion):
            fx, fd = _relu_stack(enc_rgb, x), _relu_stack(enc_d, d)
            skips.append(fuse(fx, fd))
            x, d = F.max_pool2d(fx, 2), F.max_pool2d(fd, 2)
        y = self.bottleneck_fusion(x, d)
        for i in reversed(range(self.depth)):
            skip = skips[i]
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = _relu_stack(self.decoders[i], torch.cat([y, skip], dim=1))
        return self.classifier(y)


_COPIES = {SegNet: SegNetInference, TempNet: TempNetInference, FuseNet: FuseNetInference, SSMA: SSMAInference}


def inference_copy(model: nn.Module) -> nn.Module:
    """The folded inference module of a trained SegNet / TempNet / FuseNet / SSMA (TypeError for others).

    ``model`` is read, never changed; its batch-norm running statistics are used (eval-mode semantics).
    """
    for kind, copy in _COPIES.items():
        if type(model) is kind:
            return copy(model).eval().requires_grad_(False).to(next(model.parameters()).device)
    raise TypeError(f"no inference copy for {type(model).__name__}; known: {[k.__name__ for k in _COPIES]}")


class FusionGraph(nn.Module):
    """Every network a front-end runs per frame, as one graph: ``forward(rgb, depth) -> outputs``.

    ``experts``: ``(modality, inference module)`` per modality expert, in fusion order; ``tempnets``: one
    TempNet inference module per expert (or None); ``leak``: an RGB-D model (or None); ``single``: instead
    of all that, one network (``(modality or "rgbd", module)``) whose logits are the output.

    Outputs (a tuple): single -> ``(logits,)``; otherwise the experts' stacked logits ``(E, B, C, H, W)``,
    then the TempNets' per-image mean temperatures ``(E, B)`` if any (their maps ``(E, B, H, W)`` with
    ``tempnet_maps``, for the region front-ends), then ``input_maps`` (a pure tensor function, ``(B, C, H, W) ->
    (B, H, W)``) of each expert's input stacked ``(E, B, H, W)`` if given, then the leak's logits if any.
    """

    def __init__(self, experts: list[tuple[str, nn.Module]] | None = None, tempnets: list[nn.Module] | None = None,
                 leak: nn.Module | None = None, single: tuple[str, nn.Module] | None = None,
                 tempnet_maps: bool = False, input_maps=None) -> None:
        super().__init__()
        experts = list(experts or [])
        if (single is None) == (not experts and leak is None):
            raise ValueError("FusionGraph takes either single or experts (and/or a leak)")
        if tempnets is not None and len(tempnets) != len(experts):
            raise ValueError(f"{len(tempnets)} TempNets for {len(experts)} experts")
        self.single_input = None if single is None else single[0]
        self.single = None if single is None else single[1]
        self.modalities = [m for m, _ in experts]
        self.experts = nn.ModuleList(e for _, e in experts)
        self.tempnets = None if tempnets is None else nn.ModuleList(tempnets)
        self.leak = leak
        self.tempnet_maps = bool(tempnet_maps)
        self.input_maps = input_maps

    def check_inputs(self, rgb: torch.Tensor, depth: torch.Tensor) -> None:
        """The eager models' input checks, once for the whole graph (ValueError on a bad shape)."""
        nets = [self.single] if self.single is not None else [*self.experts, *(self.tempnets or []), self.leak]
        nets = [n for n in nets if n is not None]
        check_channels(rgb, RGB_CHANNELS, "front-end", "rgb")
        check_channels(depth, DEPTH_CHANNELS, "front-end", "depth")
        if rgb.shape[0] != depth.shape[0] or rgb.shape[-2:] != depth.shape[-2:]:
            raise ValueError(f"rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} differ in batch or size")
        check_divisible(rgb, max(2 ** int(getattr(n, "depth", 0)) for n in nets), "front-end")

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = {"rgb": rgb, "depth": depth}
        if self.single is not None:
            if self.single_input == "rgbd":
                return (self.single(rgb, depth),)
            return (self.single(x[self.single_input]),)
        out = []
        if len(self.experts):
            out.append(torch.stack([e(x[m]) for m, e in zip(self.modalities, self.experts)]))
            if self.tempnets is not None and self.tempnet_maps:
                out.append(torch.stack([t(x[m])[:, 0] for m, t in zip(self.modalities, self.tempnets)]))
            elif self.tempnets is not None:
                out.append(torch.stack([t.image_mean(x[m]) for m, t in zip(self.modalities, self.tempnets)]))
            if self.input_maps is not None:
                out.append(torch.stack([self.input_maps(x[m]) for m in self.modalities]))
        if self.leak is not None:
            out.append(self.leak(rgb, depth))
        return tuple(out)


BACKENDS = ("auto", "onnxruntime", "torch", "eager")
"""Inference backends: ``onnxruntime`` (CPU; the graph exported to ONNX once, at load), ``torch`` (the
folded graph under ``torch.inference_mode``), ``eager`` (the trained modules as they are), ``auto``
(onnxruntime on CPU when it and ``onnx`` are installed, else torch)."""


def onnxruntime_available() -> bool:
    """Whether ONNX Runtime and the ``onnx`` package (torch's exporter needs it) can be imported."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(backend: str, device: torch.device) -> str:
    """``backend`` with ``"auto"`` resolved for ``device`` (ValueError for unknown or unavailable ones)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown inference backend {backend!r}; valid: {list(BACKENDS)}")
    if backend == "auto":  # ONNX Runtime on the CPU; the folded torch graph on an accelerator; meta: shapes only
        if device.type == "meta":
            return "eager"
        return "onnxruntime" if device.type == "cpu" and onnxruntime_available() else "torch"
    if backend == "onnxruntime":
        if device.type != "cpu":
            raise ValueError(f"backend 'onnxruntime' runs on the CPU only, not {device}; use 'torch' there")
        if not onnxruntime_available():
            raise ValueError("backend 'onnxruntime' needs the onnxruntime and onnx packages (pip install onnxruntime "
                             "onnx); 'torch' works without them")
    return backend


class FrontEndGraph(nn.Module):
    """A front-end end to end: ``finish(networks(rgb, depth))`` -> a tuple of tensors.

    ``networks``: a ``FusionGraph``; ``finish``: the front-end's own code turning its outputs into results
    (UNOFusion's ``finish_graph``: ``uno_fuse``; a single network's softmax), traced into the ONNX graph
    with the networks, so ONNX Runtime runs the fusion too. ``output_axes``: per output, dim -> name of
    its dynamic axes (``"batch"``, ``"height"``, ``"width"``) for the export.
    """

    def __init__(self, networks: FusionGraph, finish, output_axes: list[dict[int, str]]) -> None:
        super().__init__()
        self.networks, self.finish, self.output_axes = networks, finish, output_axes

    def check_inputs(self, rgb: torch.Tensor, depth: torch.Tensor) -> None:
        self.networks.check_inputs(rgb, depth)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.finish(self.networks(rgb, depth)))


def _softmax_symbolic(log: bool):
    """ONNX symbolic for (log-)softmax over any axis as reductions: ORT's Softmax transposes when the axis is
    not the last one (the class axis of NCHW maps is not), which costs more than all of the fusion."""
    from torch.onnx import symbolic_helper

    @symbolic_helper.parse_args("v", "i", "none")
    def symbolic(g, x, dim, dtype=None):
        shifted = g.op("Sub", x, g.op("ReduceMax", x, axes_i=[dim], keepdims_i=1))
        exp = g.op("Exp", shifted)
        total = g.op("ReduceSum", exp, g.op("Constant", value_t=torch.tensor([dim], dtype=torch.long)), keepdims_i=1)
        return g.op("Sub", shifted, g.op("Log", total)) if log else g.op("Div", exp, total)

    return symbolic


def _mean_symbolic(g, x, *args):
    """ONNX symbolic for ``mean`` over several dims as one ReduceMean per dim (a cascade): a single ReduceMean
    over a 64x64 map sums 4096 floats in a row and can be ~1e-6 off torch's pairwise sum; the cascade is as
    close as torch's own (UNO's δ is a ratio of such means and may sit on its clamp at σ = 0)."""
    from torch.onnx import symbolic_helper

    if len(args) < 2:  # mean(x, dtype): everything
        return g.op("ReduceMean", x, keepdims_i=0)
    dims = symbolic_helper._maybe_get_const(args[0], "is")
    keep = bool(symbolic_helper._maybe_get_const(args[1], "i"))
    rank = symbolic_helper._get_tensor_rank(x)
    axes = sorted({d % rank for d in dims}, reverse=True)
    for axis in axes:
        x = g.op("ReduceMean", x, axes_i=[axis], keepdims_i=1)
    if keep:
        return x
    return g.op("Squeeze", x, g.op("Constant", value_t=torch.tensor(sorted(axes), dtype=torch.long)))


ONNX_OPSET = 17
MAX_SESSIONS = 8
"""ONNX Runtime sessions kept per CompiledGraph, one per input shape (exports are static-shaped: dynamic
shapes cost more in shape arithmetic than the fusion itself at batch 1)."""


class CompiledGraph:
    """A ``FrontEndGraph`` ready to run: ``__call__(rgb, depth) -> tuple of torch tensors`` (no gradients).

    ``backend="torch"``: the graph itself under ``torch.inference_mode``. ``backend="onnxruntime"``: the
    graph exported to ONNX for each input shape met (the first at construction, from ``example``; up to
    ``MAX_SESSIONS`` kept) and run by an ONNX Runtime CPU session with as many intra-op threads as torch
    uses (sessions are rebuilt if ``torch.set_num_threads`` changes).
    """

    def __init__(self, graph: FrontEndGraph, backend: str, example: tuple[torch.Tensor, torch.Tensor]) -> None:
        if backend not in ("torch", "onnxruntime"):
            raise ValueError(f"CompiledGraph backend must be 'torch' or 'onnxruntime', got {backend!r}")
        self.graph, self.backend = graph.eval(), backend
        self._sessions: dict[tuple, tuple] = {}
        if backend == "onnxruntime":
            self._session(tuple(example[0].shape), tuple(example[1].shape))

    def export(self, rgb_shape: tuple[int, ...], depth_shape: tuple[int, ...]) -> bytes:
        """The graph as a serialized ONNX model for inputs of these shapes."""
        import io
        import warnings

        example = (torch.zeros(rgb_shape), torch.zeros(depth_shape))
        outputs = [f"out{i}" for i in range(len(self.graph.output_axes))]
        buf = io.BytesIO()
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            symbolics = {"softmax": _softmax_symbolic(False), "log_softmax": _softmax_symbolic(True),
                         "mean": _mean_symbolic}
            for op, fn in symbolics.items():
                torch.onnx.register_custom_op_symbolic(f"aten::{op}", fn, ONNX_OPSET)
            try:
                torch.onnx.export(self.graph, example, buf, dynamo=False, input_names=["rgb", "depth"],
                                  output_names=outputs, opset_version=ONNX_OPSET)
            finally:
                for op in symbolics:
                    torch.onnx.unregister_custom_op_symbolic(f"aten::{op}", ONNX_OPSET)
        return buf.getvalue()

    def _session(self, rgb_shape: tuple[int, ...], depth_shape: tuple[int, ...]) -> tuple:
        threads = torch.get_num_threads()
        key = (rgb_shape, depth_shape, threads)
        if key not in self._sessions:
            import onnxruntime as ort

            so = ort.SessionOptions()
            so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
            so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            so.log_severity_level = 3
            session = ort.InferenceSession(self.export(rgb_shape, depth_shape), so, providers=["CPUExecutionProvider"])
            while len(self._sessions) >= MAX_SESSIONS:
                self._sessions.pop(next(iter(self._sessions)))
            self._sessions[key] = (session, tuple(i.name for i in session.get_inputs()))
        return self._sessions[key]

    def __call__(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if self.backend == "torch":
            with torch.inference_mode():
                return self.graph(rgb, depth)
        session, inputs = self._session(tuple(rgb.shape), tuple(depth.shape))
        feed = {"rgb": rgb, "depth": depth}
        arrays = {k: feed[k].detach().contiguous().numpy() for k in inputs}
        return tuple(torch.from_numpy(a) for a in session.run(None, arrays))
