"""Quantization recipes of onnx-export.md §3: decoder int4/int8 weight-only MatMulNBits, CLIP int8 per-channel dynamic.

The small memory networks and heads stay fp32 (no measurement showed a gain; they are a few ms).
"""

from __future__ import annotations

import logging
from pathlib import Path

import onnx

log = logging.getLogger(__name__)


def quantize_matmul_nbits(src: Path, dst: Path, bits: int, block_size: int = 32, external_data: bool = False) -> Path:
    """Weight-only RTN block quantization of every MatMul (com.microsoft.MatMulNBits, symmetric, accuracy_level 4)."""
    from onnxruntime.quantization.matmul_nbits_quantizer import DefaultWeightOnlyQuantConfig, MatMulNBitsQuantizer

    cfg = DefaultWeightOnlyQuantConfig(block_size=block_size, is_symmetric=True, accuracy_level=4, bits=bits,
                                       op_types_to_quantize=("MatMul",))
    q = MatMulNBitsQuantizer(onnx.load(str(src)), bits=bits, block_size=block_size, is_symmetric=True,
                             accuracy_level=4, op_types_to_quantize=("MatMul",), algo_config=cfg)
    q.process()
    _save(q.model.model, dst, external_data)
    return dst


def quantize_dynamic_int8(src: Path, dst: Path, per_channel: bool, external_data: bool = False) -> Path:
    """`quantize_dynamic` int8 of the MatMuls (MatMulInteger; activations quantized per tensor at run time)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8, per_channel=per_channel,
                     op_types_to_quantize=["MatMul"], use_external_data_format=external_data,
                     extra_options={"MatMulConstBOnly": True})
    return dst


def convert_fp16(src: Path, dst: Path, keep_io_types: bool, external_data: bool = False) -> Path:
    """fp32 -> fp16 weights and compute (onnxruntime.transformers.float16); `keep_io_types` keeps fp32 inputs and
    outputs (the towers), else every float input and output is fp16 too (the decoder: embeds, KV cache, logits)."""
    from onnxruntime.transformers.float16 import convert_float_to_float16

    model = convert_float_to_float16(onnx.load(str(src)), keep_io_types=keep_io_types,
                                     disable_shape_infer=external_data)
    _save(model, dst, external_data)
    return dst


def _save(model: onnx.ModelProto, dst: Path, external_data: bool) -> None:
    if external_data:
        onnx.save(model, str(dst), save_as_external_data=True, all_tensors_to_one_file=True,
                  location=dst.name + ".data")
    else:
        onnx.save(model, str(dst))
