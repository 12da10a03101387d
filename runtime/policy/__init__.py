"""The 3D-VLM policy: tokens, the reference prompt, KV-cache generation over onnxruntime, constrained decoding of
the action grammar, and the action parser (issue 6; dynam3d-reference.md §7). No torch here: ORT and tokenizers only.
"""
