"""Where and when each view template was linked to the pose cells: one record per template
(:class:`ViewLink`), kept by template id (:class:`ViewLinks`), and the choice of which of a
familiar view's templates may inject (docs/design.md#view-calibration).

A template is linked once, in the frame that made it (the loop's ``learn`` stage, after its
``map`` stage): the pose cells' P, the estimate's heading and height, the time, the
experience the loop was at, and the heading's c of :mod:`slam.heading`. Where a link lies
in the map is where the map has that experience now (relaxed since).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Mapping

import numpy as np
from numpy.typing import NDArray

from .local_view import ViewResult

__all__ = ["ViewLink", "ViewLinks"]


@dataclass
class ViewLink:
    """A template's link: what the loop was when the template was learnt."""

    pose_cells: NDArray[np.float64]   # P of eqs. (27)-(28): (x', y', z', theta') in cells
    yaw_rad: float                    # the estimate's heading
    height_m: float                   # the estimate's height
    t_s: float                        # flight time
    experience_id: int                # the experience the loop was at
    heading_c_rad: float              # the estimate's heading less the raw gyroscope's (slam.heading)


class ViewLinks(Mapping[int, ViewLink]):
    """The links of the templates, by template id (a read-only mapping; :meth:`add` links)."""

    def __init__(self) -> None:
        self._links: dict[int, ViewLink] = {}

    def __getitem__(self, template_id: int) -> ViewLink:
        return self._links[template_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._links)

    def __len__(self) -> int:
        return len(self._links)

    def add(self, template_id: int, link: ViewLink) -> None:
        """Link template ``template_id``."""
        self._links[int(template_id)] = link

    def age_s(self, template_id: int, t_s: float) -> float:
        """How long ago template ``template_id`` was linked (inf if it has no link)."""
        link = self._links.get(template_id)
        return t_s - (link.t_s if link is not None else -math.inf)

    def nearby(self, view: ViewResult, experience_map, newest: int, min_age: int, max_height_m: float,
               here_xyz: NDArray[np.float64]) -> tuple[list[int], NDArray[np.float64]]:
        """Of the view's matches within the threshold, those with links, at least ``min_age``
        templates older than the ``newest`` and learnt within ``max_height_m`` of the height
        of ``here_xyz`` (``inject_max_height_m``, the guard): their positions in
        ``view.matches`` and the map distance (x, y) from ``here_xyz`` to where their links
        were learnt (m)."""
        height = float(here_xyz[2])
        links = self._links
        pos = [i for i, j in enumerate(view.matches[: view.close_matches])
               if newest - j >= min_age and int(j) in links and abs(height - links[int(j)].height_m) <= max_height_m]
        if not pos:
            return pos, np.zeros(0)
        where = experience_map.positions_of([links[int(view.matches[i])].experience_id for i in pos])
        return pos, np.hypot(where[:, 0] - here_xyz[0], where[:, 1] - here_xyz[1])
