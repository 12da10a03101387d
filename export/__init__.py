"""The export stage: PyTorch models to a verified ONNX build (ONNX files, tokenizer, manifest.json). Needs torch."""
