"""`ImageArray`: an image set kept compact in memory and handed to the trainer as float32 batches."""

from __future__ import annotations

import numpy as np
import torch

from demospace.errors import DataError


class ImageArray:
    """Images (N, C, H, W) stored as uint8 (or float32) and returned as float32 / `divisor`.

    The trainer only needs `len()` and indexing by a tensor of indices, so a 500,000-image
    three-dots cache (white sub-pixel counts 0..100, divisor 100) takes 2 GB instead of 8."""

    def __init__(self, data: np.ndarray | torch.Tensor, divisor: float = 1.0) -> None:
        t = torch.as_tensor(data)
        if t.dim() != 4:
            raise DataError(f"images must be (N, C, H, W); got shape {tuple(t.shape)}.")
        if t.dtype not in (torch.uint8, torch.float32):
            t = t.float()
        self.data, self.divisor = t, float(divisor)

    def __len__(self) -> int:
        return self.data.shape[0]

    @property
    def device(self) -> torch.device:
        return self.data.device

    def to(self, device: torch.device | str) -> ImageArray:
        """The same images stored on `device` (still as bytes: batches are converted there)."""
        return ImageArray(self.data.to(device), self.divisor)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return tuple(self.data.shape)  # type: ignore[return-value]

    def __getitem__(self, index: torch.Tensor | slice | int) -> torch.Tensor:
        part = self.data[index]
        if part.dim() == 3:
            part = part[None]
        # float32 division: count / 100 rounds exactly like the float64 mean of the 10x render
        return part.float() / self.divisor if self.divisor != 1.0 else part.float()

    def split(self, n_val: int) -> tuple[ImageArray, ImageArray | None]:
        """(first N - n_val images, last n_val images or None)."""
        if n_val <= 0:
            return self, None
        if n_val >= len(self):
            raise DataError(f"cannot hold out {n_val} of {len(self)} images; lower data.val_fraction.")
        return (ImageArray(self.data[:-n_val], self.divisor), ImageArray(self.data[-n_val:], self.divisor))
