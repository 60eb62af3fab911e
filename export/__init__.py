"""ascsw.export: checkpoint -> ONNX / TorchScript / torch.export, fused, fp16 and int8, parity-verified bundle.

Needs the [export] extra (torch, onnx, onnxscript, onnxslim); heavy imports happen inside the functions.
"""
