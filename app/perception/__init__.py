"""Server-side perception: an ONNX COCO detector run by onnxruntime.

The pure parts (``letterbox``, ``decoders``, ``nms``, ``layouts``) work on numpy arrays
and shapes; ``images`` (Pillow) and ``detector`` (onnxruntime) are the rim.
"""
