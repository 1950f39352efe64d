"""The E2PN encoder shared by source and target: surfels -> 12 per-anchor descriptors."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ._config import ModelConfig
from ._group import IcosahedralGroup
from ._layers import E2PNBlock

__all__ = ["E2PNEncoder"]


class E2PNEncoder(nn.Module):
    """Stack of :class:`E2PNBlock` and per-anchor max pooling, exactly I-equivariant.

    For input rotated by a group element ``g`` the output permutes its anchors,
    ``enc(g x)[:, perm[g, a]] = enc(x)[:, a]``; it is invariant to translations (only relative
    coordinates and centred coordinates enter).

    Parameters
    ----------
    config : ModelConfig, optional
        Uses ``layers``, ``descriptor_channels``, kernel widths, ``normal_branch``,
        ``oriented_normals``, ``pool_xyz``, ``leaky_slope`` and ``conv_mode``.
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        if config is not None and not isinstance(config, ModelConfig):  # as SurfelRegNet's
            raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
        config = config or ModelConfig()
        self.group = IcosahedralGroup()
        blocks = []
        channels = 1
        for layer in config.layers:
            blocks.append(
                E2PNBlock(
                    channels,
                    layer.channels,
                    radius=layer.radius,
                    neighbours=layer.neighbours,
                    stride=layer.stride,
                    normal_branch=config.normal_branch,
                    kernel_ratio=config.kernel_ratio,
                    sigma_ratio=config.sigma_ratio,
                    normal_sigma=config.normal_sigma,
                    oriented_normals=config.oriented_normals,
                    leaky_slope=config.leaky_slope,
                    mode=config.conv_mode,
                )
            )
            channels = layer.channels
        self.blocks = nn.ModuleList(blocks)
        self.pool_xyz = config.pool_xyz
        # A 1x1 convolution shared by all anchors (a Linear on the channel axis).
        self.pool = nn.Linear(channels + int(config.pool_xyz), config.descriptor_channels)
        self.out_channels = config.descriptor_channels

    def forward(
        self,
        positions: Tensor,
        normals: Tensor,
        weights: Tensor,
        matmul_dtype: torch.dtype | None = None,
    ) -> Tensor:
        """Encode a batch of normalised clouds.

        Parameters
        ----------
        positions : (B, N, 3) Tensor
            Centred, scaled positions in farthest-point order (prefixes are the subsamples).
        normals : (B, N, 3) Tensor
            Unit normals.
        weights : (B, N) Tensor
            Confidence ``1 - eps`` in [0, 1]; weights every neighbour.
        matmul_dtype : torch.dtype, optional
            Dtype of the anchor convolutions' products at inference (see
            :meth:`KernelConv.forward`; default: the input's).

        Returns
        -------
        (B, 12, D) Tensor
            One descriptor per anchor, anchors in the group's vertex order.
        """
        b, n, _ = positions.shape
        features = positions.new_ones(b, n, 1, 12)  # E2PN's constant occupancy feature
        for block in self.blocks:
            features = block(features, positions, normals, weights, matmul_dtype=matmul_dtype)
            m = features.shape[1]
            positions, normals, weights = positions[:, :m], normals[:, :m], weights[:, :m]
        return self.pool_descriptors(features, positions)

    def levels(
        self,
        positions: Tensor,
        normals: Tensor,
        weights: Tensor,
        matmul_dtype: torch.dtype | None = None,
    ) -> list[tuple[Tensor, Tensor, Tensor, Tensor]]:
        """Per-surfel quotient features after every block (the correspondence head's input).

        The same blocks as :meth:`forward` (which stays the global path, untouched), without the
        pooling. Each level's points are a prefix of the input's farthest-point order.

        Parameters
        ----------
        positions, normals, weights, matmul_dtype
            As :meth:`forward`.

        Returns
        -------
        list of (positions (B, M, 3), normals (B, M, 3), weights (B, M), features (B, M, C, 12))
            One entry per block, coarser down the list; features permute their anchor axis
            with a group rotation of the input, ``F'[..., perm[g, a]] = F[..., a]``.
        """
        b, n, _ = positions.shape
        features = positions.new_ones(b, n, 1, 12)
        out = []
        for block in self.blocks:
            features = block(features, positions, normals, weights, matmul_dtype=matmul_dtype)
            m = features.shape[1]
            positions, normals, weights = positions[:, :m], normals[:, :m], weights[:, :m]
            out.append((positions, normals, weights, features))
        return out

    def pool_descriptors(self, features: Tensor, positions: Tensor) -> Tensor:
        """Per-anchor 1x1 convolution, ReLU and max over points.

        Parameters
        ----------
        features : (B, M, C, 12) Tensor
            Output of the last block.
        positions : (B, M, 3) Tensor
            Its (normalised) points.

        Returns
        -------
        (B, 12, D) Tensor
        """
        if self.pool_xyz:
            # v_a . x is unchanged when x -> g x moves anchor a to perm[g, a] (section-frame
            # coordinates s_a^T x would not be).
            coord = positions @ self.group.vertices.to(positions.dtype).T  # (B, M, 12)
            features = torch.cat([features, coord.unsqueeze(2)], dim=2)
        x = torch.einsum("bmca,dc->bmad", features, self.pool.weight) + self.pool.bias
        return torch.relu(x).amax(dim=1)  # (B, 12, D)
