"""Write episodes as a dataset the training stacks load as they are: LeRobot v3.0 and v2.1,
and robomimic-style HDF5.

The server's export jobs (`POST /mixes/{id}/exports`) and `winnow-client convert
mcap-to-lerobot` both call `write`, so a local conversion and a server export of the same
episodes give the same files. The pieces:

- `source.SourceEpisode`: one episode's streams as decoded (actions, states, camera frames as
  encoded images) with its provenance, repeats and keep range;
- `frames`: one frame clock per episode (the action stream's own, or a resampled `fps` grid),
  and what could not be aligned to it;
- `lerobot` and `robomimic`: the on-disk layouts;
- `split`: a validation split by a grouping key with no group on both sides;
- `archive`: a byte-reproducible tar of the written directory.

Needs `pyarrow` (LeRobot), `h5py` (HDF5) and `pillow` (camera frames):
`pip install 'winnow-client[export]'`.
"""

from winnow_client.export.source import Camera, SourceEpisode
from winnow_client.export.writer import FORMATS, Options, Report, write

__all__ = ["FORMATS", "Camera", "Options", "Report", "SourceEpisode", "write"]
