"""Reusable network blocks."""

from demospace.nn.conv import ConvEncoder, UpsampleConvDecoder, conv_out_length

__all__ = ["ConvEncoder", "UpsampleConvDecoder", "conv_out_length"]
