"""Export a trained densifier to ONNX (fp32, fixed image size) and check it with onnxruntime.

The graph takes ``intensity`` and ``depth`` (B, 1, H, W) and returns ``compensated`` (L3),
``intensity`` (L2) and ``depth`` (D2). The deformable convolution of the AFM exports as the ONNX
``DeformConv`` operator (opset 19+, through the dynamo exporter, which needs onnxscript); the DCM's
closed-form normals are plain elementwise ops. The per-pixel bearings are baked in as a constant, so
the file is for one image size (the panorama 240 x 1380 or a 240 x 480 view by default).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np



def _wrapper(model, height: int, width: int):
    import torch

    class Exported(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = model
            if getattr(model, "dcm", None) is not None:
                self.register_buffer("bearings", model.bearings(height, width, "cpu").clone())

        def forward(self, intensity, depth):
            if hasattr(self.net, "unet"):
                L2, D2 = self.net.unet(intensity, depth)
                L3 = self.net.dcm(L2, D2, self.bearings)[0] if self.net.dcm is not None else L2
            else:
                o = self.net(intensity, depth)
                L2, D2 = o["intensity"], o["depth"]
                L3 = o.get("compensated", L2)
            return L3, L2, D2

    return Exported().eval()


def export_onnx(model, out: str | Path, height: int, width: int, batch: int = 1,
                check: bool = True) -> dict:
    """Write ``out``; with ``check`` run onnxruntime on a random sparse input and return the
    largest absolute difference to torch per output."""
    import torch

    from superlidar.io.atomic import atomic_path, native_path

    model = model.float().eval().to(memory_format=torch.contiguous_format)
    wrapped = _wrapper(model, height, width)
    g = torch.Generator().manual_seed(0)
    mask = (torch.rand(batch, 1, height, width, generator=g) < 0.3).float()
    inten = torch.rand(batch, 1, height, width, generator=g) * mask
    depth = (1 + 30 * torch.rand(batch, 1, height, width, generator=g)) * mask
    with atomic_path(out, suffix=".onnx") as tmp:
        with torch.no_grad():
            prog = torch.onnx.export(wrapped, (inten, depth), dynamo=True,
                                     input_names=["intensity", "depth"],
                                     output_names=["compensated", "raw_intensity", "depth_out"])
            prog.save(native_path(tmp, "--out"))
        result = {"path": str(out)}
        if check:
            import onnxruntime as ort

            sess = ort.InferenceSession(tmp.read_bytes(), providers=["CPUExecutionProvider"])
            got = sess.run(None, {"intensity": inten.numpy(), "depth": depth.numpy()})
            with torch.no_grad():
                ref = [t.numpy() for t in wrapped(inten, depth)]
            result["max_abs_diff"] = {n: float(np.abs(a - b).max()) for n, a, b in
                                      zip(("compensated", "raw_intensity", "depth"), got, ref)}
    return result
