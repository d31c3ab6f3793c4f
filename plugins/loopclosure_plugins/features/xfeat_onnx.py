"""XFeat's network exported to ONNX in memory and run by onnxruntime, a stand-in for the torch module on a CPU.

On this project's 2-core machine onnxruntime runs the network on a 640x480 image in about 0.7 of
torch's time on one thread (its convolutions on these small channel counts are faster), with the
same outputs to 1e-4. The export takes about two seconds when the plugin is created; nothing is
written to disk. XFeat's ``_unfold2d`` (``Tensor.unfold``, which ONNX cannot export with a free
image size) is replaced by ``pixel_unshuffle``, which orders the channels the same way.
"""

from __future__ import annotations

import io
import warnings

import torch

from loopclosure.errors import PluginError

INSTALL = "pip install onnx onnxruntime"


def _space_to_depth(x, ws: int = 2):
    import torch.nn.functional as F

    return F.pixel_unshuffle(x, ws)


class OnnxNetwork(torch.nn.Module):
    """In place of ``XFeatModel``: an N x 1 x H x W float tensor in, (feats, keypoint logits,
    reliability) as torch tensors out, any N, H and W (multiples of 32, as XFeat's preprocessing gives)."""

    def __init__(self, net, threads: int) -> None:
        super().__init__()
        try:
            import onnxruntime
        except ImportError as exc:
            raise PluginError(f"features plugin 'xfeat' with runtime=onnx needs onnxruntime: {INSTALL} ({exc})") from None
        net = net.eval()
        net._unfold2d = _space_to_depth
        buffer = io.BytesIO()
        example = torch.zeros(1, 1, 64, 64)
        try:
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the tracer's notes on the legacy exporter and constant shapes
                torch.onnx.export(net, example, buffer, input_names=["image"],
                                  output_names=["feats", "keypoints", "heatmap"], opset_version=17, dynamo=False,
                                  dynamic_axes={"image": {0: "batch", 2: "height", 3: "width"}})
        except (ImportError, torch.onnx.OnnxExporterError) as exc:
            raise PluginError(f"features plugin 'xfeat' with runtime=onnx needs onnx to export the network: "
                              f"{INSTALL} ({exc})") from None
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # warnings about unused initialisers are not the user's concern
        self._session = onnxruntime.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])

    def forward(self, x):
        feats, keypoints, heatmap = self._session.run(None, {"image": x.detach().cpu().numpy()})
        return torch.from_numpy(feats), torch.from_numpy(keypoints), torch.from_numpy(heatmap)
