"""
PCL readers and reference implementations (private; loaded on first use)
"""
from __future__ import annotations
import collections.abc
import numpy
import numpy.typing
import typing
__all__: list[str] = ['bench_voxel_normals', 'estimate_normals', 'pcl_version', 'read_pcd', 'read_ply', 'voxel_normals', 'write_pcd']
def bench_voxel_normals(points: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], voxel_size: typing.SupportsFloat | typing.SupportsIndex, k: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> dict:
    ...
def estimate_normals(points: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], k: typing.SupportsInt | typing.SupportsIndex, viewpoint: typing.Annotated[collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex], "FixedSize(3)"]) -> numpy.typing.NDArray[numpy.float32]:
    ...
def read_pcd(path: str) -> tuple:
    ...
def read_ply(path: str) -> tuple:
    ...
def voxel_normals(points: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], voxel_size: typing.SupportsFloat | typing.SupportsIndex, k: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> tuple[numpy.typing.NDArray[numpy.float32], numpy.typing.NDArray[numpy.float32], float, float]:
    ...
def write_pcd(path: str, points: typing.Annotated[numpy.typing.ArrayLike, numpy.float32]) -> None:
    ...
pcl_version: str = '1.13.0'
