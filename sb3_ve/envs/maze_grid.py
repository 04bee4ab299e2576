"""
Maze grids of the paper's navigation tasks and everything computed on the grid alone.

The U, S, W and Π maps are those of Kim et al. (2023), which the VE paper follows (§5.1, Fig. 3):
``1`` is a wall, ``0`` a free cell and ``"r"`` the start of the hardest task (a free cell too). The
big "Large" and "Giant" maps are gymnasium-robotics' ``LARGE_MAZE`` and OGBench's giant maze; they
have no ``"r"``, so their hardest task is the farthest pair of cells. Cells are indexed
``(row, col)`` with row 0 at the top, as in gymnasium-robotics' ``maze_map``.

World coordinates are gymnasium-robotics' (:meth:`gymnasium_robotics.envs.maze.maze_v4.Maze.cell_rowcol_to_xy`):
the maze is centred on the origin, x grows with the column, y *decreases* with the row, and a cell
is ``cell_size`` wide (1 for the point mass, 4 for the Ant).

:class:`MazeGrid` holds the grid, breadth-first-search distances between free cells (4-connected
moves), the hardest task, the sides of the U-maze for the constrained tasks (paper Fig. 8), the
stitching split (training tasks at most :data:`STITCH_CELLS` cells apart, evaluation tasks farther),
the oracle-subgoal table (paper Fig. 7 right, App. D.1) and the waypoints of a scripted controller.
It needs no MuJoCo, so it is cheap to build.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

MazeCell = int | str
MazeMap = Sequence[Sequence[MazeCell]]

#: start cell of the hardest task in the maps below
RESET = "r"

# fmt: off
U_MAZE: list[list[MazeCell]] = [
    [1, 1, 1, 1, 1],
    [1, "r", 0, 0, 1],
    [1, 1, 1, 0, 1],
    [1, 0, 0, 0, 1],
    [1, 1, 1, 1, 1],
]
S_MAZE: list[list[MazeCell]] = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, "r", 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 0, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]
W_MAZE: list[list[MazeCell]] = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, "r", 1, 1, 1, 0, 1],
    [1, 1, 1, 0, 0, 0, 1],
    [1, 0, 1, 1, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]
PI_MAZE: list[list[MazeCell]] = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, "r", 1, 0, 0, 1],
    [1, 0, 1, 1, 1, 0, 1],
    [1, 0, 0, 1, 0, 0, 1],
    [1, 1, 0, 1, 0, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]
# gymnasium-robotics' LARGE_MAZE (gymnasium_robotics.envs.maze.maps, PointMaze_Large-v3; also D4RL's
# and OGBench's "large" maze), without its "r" / "g" cells: the hardest task is the farthest BFS pair
LARGE_MAZE: list[list[MazeCell]] = [
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1],
    [1, 0, 1, 1, 0, 1, 0, 1, 0, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1],
    [1, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 1],
    [1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 1],
    [1, 1, 0, 1, 0, 1, 0, 1, 0, 1, 1, 1],
    [1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
]
# OGBench's "giant" maze (github.com/seohongpark/ogbench, ogbench/locomaze/maze.py, maze_type="giant");
# the hardest task is the farthest BFS pair
GIANT_MAZE: list[list[MazeCell]] = [
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
    [1, 0, 1, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 1],
    [1, 0, 1, 0, 1, 1, 0, 1, 0, 1, 0, 0, 1, 1, 0, 1],
    [1, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1],
    [1, 0, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 0, 1, 0, 1],
    [1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 1],
    [1, 1, 1, 0, 1, 0, 1, 0, 0, 1, 0, 1, 0, 1, 1, 1],
    [1, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1],
    [1, 0, 1, 0, 1, 0, 1, 1, 1, 1, 1, 1, 0, 1, 0, 1],
    [1, 0, 1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
]
# fmt: on

#: the maps by name: the paper's U, S, W and Π ("Pi") mazes, and the big "Large" and "Giant" mazes
MAZE_MAPS: dict[str, list[list[MazeCell]]] = {
    "U": U_MAZE,
    "S": S_MAZE,
    "W": W_MAZE,
    "Pi": PI_MAZE,
    "Large": LARGE_MAZE,
    "Giant": GIANT_MAZE,
}

#: Sides of the U-maze for the constrained tasks (paper Fig. 8), as sets of (row, col) cells.
#: The upper arm is row 1, the lower arm row 3; the bend (2, 3) joining them belongs to both
#: sides. A task (start cell, goal cell) is *same-side* if both cells lie on one side, and
#: *cross-side* if one lies in the upper arm and the other in the lower arm (so its shortest path
#: goes through the bend). Every pair of distinct free cells is exactly one of the two.
U_MAZE_SIDES: tuple[frozenset[tuple[int, int]], frozenset[tuple[int, int]]] = (
    frozenset({(1, 1), (1, 2), (1, 3), (2, 3)}),
    frozenset({(2, 3), (3, 1), (3, 2), (3, 3)}),
)

#: sides of the mazes that have constrained tasks
MAZE_SIDES: dict[str, tuple[frozenset[tuple[int, int]], ...]] = {"U": U_MAZE_SIDES}

#: Longest shortest path, in cells, of a stitching training task: OGBench's stitch datasets are made of
#: trajectories to goals 4 cells away (``adj_steps = 4`` in OGBench's ``generate_locomaze.py``).
STITCH_CELLS = 4

#: task distributions: start and goal cells drawn uniformly over ordered pairs of distinct free
#: cells ("uniform"), of same-side or cross-side cells ("same_side", "cross_side", mazes with
#: sides only), of cells at most :data:`STITCH_CELLS` apart ("stitch", the stitching training
#: tasks) or more than :data:`STITCH_CELLS` apart ("far", their evaluation tasks: no training task
#: covers one), or the hardest task ("hardest")
TASKS = ("uniform", "same_side", "cross_side", "hardest", "stitch", "far")

# BFS neighbour order (fixes the path among equally short ones): up, down, left, right
_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


def resolve_maze(maze: str | MazeMap) -> tuple[str | None, list[list[MazeCell]]]:
    """
    Name and map of a maze given by name or as a map.

    :param maze: one of ``"U"``, ``"S"``, ``"W"``, ``"Pi"`` (also ``"Π"``), ``"Large"``, ``"Giant"``, or a map (list of rows of
        ``1`` wall / ``0`` free / ``"r"`` hardest-task start)
    :return: ``(name or None for a custom map, map as a list of lists)``
    """
    if isinstance(maze, str):
        name = "Pi" if maze in ("Π", "pi", "PI") else maze
        if name not in MAZE_MAPS:
            raise ValueError(f"Unknown maze {maze!r}: expected one of {sorted(MAZE_MAPS)} or a maze map.")
        return name, [list(row) for row in MAZE_MAPS[name]]
    return None, [list(row) for row in maze]


class MazeGrid:
    """
    A maze grid with shortest-path (BFS) distances, hardest task, sides and oracle subgoals.

    :param maze: maze name (a key of :data:`MAZE_MAPS`) or a map: rows of ``1`` (wall),
        ``0`` (free) and at most one ``"r"`` (free, start of the hardest task). The border must be
        walls and the free cells connected.
    :param cell_size: width of a cell in world units (gymnasium-robotics' ``maze_size_scaling``:
        1 for PointMaze, 4 for AntMaze)
    :param sides: cells of each side for the same-side / cross-side tasks; None takes the maze's
        own (:data:`MAZE_SIDES`, the U-maze only) or none
    """

    def __init__(
        self,
        maze: str | MazeMap = "U",
        cell_size: float = 1.0,
        sides: Sequence[frozenset[tuple[int, int]] | set[tuple[int, int]]] | None = None,
    ):
        if not cell_size > 0:
            raise ValueError(f"cell_size must be positive, got {cell_size}.")
        self.name, self.maze_map = resolve_maze(maze)
        self.cell_size = float(cell_size)
        self._check_map()
        self.n_rows, self.n_cols = len(self.maze_map), len(self.maze_map[0])
        # gymnasium-robotics' Maze: the map centre is the world origin
        self.x_map_center = self.n_cols / 2 * self.cell_size
        self.y_map_center = self.n_rows / 2 * self.cell_size

        self.free_cells: list[tuple[int, int]] = [
            (i, j) for i in range(self.n_rows) for j in range(self.n_cols) if self.maze_map[i][j] != 1
        ]
        self._index = {cell: k for k, cell in enumerate(self.free_cells)}
        starts = [(i, j) for (i, j) in self.free_cells if self.maze_map[i][j] == RESET]
        if len(starts) > 1:
            raise ValueError(f"A maze map has at most one 'r' cell (hardest-task start), found {starts}.")

        # all-pairs BFS: distances and the next cell on a shortest path (fixed tie-breaking)
        n = len(self.free_cells)
        self.distances = np.full((n, n), -1, dtype=np.int64)
        self._parents = np.full((n, n), -1, dtype=np.int64)  # parent of v in the BFS tree rooted at u
        for u in range(n):
            self._bfs(u)
        if np.any(self.distances < 0):
            raise ValueError("The free cells of the maze map must be connected.")

        # hardest task: from "r" (or, without one, the endpoints of the longest shortest path)
        if starts:
            start = self._index[starts[0]]
        else:
            start = int(np.argmax(self.distances.max(axis=1)))
        goal = int(np.argmax(self.distances[start]))  # first farthest cell in row-major order
        self.hardest_task: tuple[tuple[int, int], tuple[int, int]] = (self.free_cells[start], self.free_cells[goal])

        if sides is None:
            sides = MAZE_SIDES.get(self.name, ()) if self.name is not None else ()
        self.sides = tuple(frozenset(side) for side in sides)
        for side in self.sides:
            walls = [cell for cell in side if cell not in self._index]
            if walls:
                raise ValueError(f"Side cells must be free cells, got walls or cells outside the maze: {walls}.")

        # oracle-subgoal table: world xy of the midpoint of the shortest path, for every cell pair
        self.centers = np.array([self.cell_to_xy(cell) for cell in self.free_cells])
        self.midpoints = np.zeros((n, n, 2))
        for u in range(n):
            for v in range(n):
                path = self.shortest_path(self.free_cells[u], self.free_cells[v])
                length = len(path) - 1
                a, b = path[length // 2], path[(length + 1) // 2]
                self.midpoints[u, v] = 0.5 * (self.cell_to_xy(a) + self.cell_to_xy(b))
        # every grid cell -> index of a free cell: itself, or for walls the free cell of nearest centre
        all_centres = np.array([[self.cell_to_xy((i, j)) for j in range(self.n_cols)] for i in range(self.n_rows)])
        nearest = np.linalg.norm(all_centres[:, :, None, :] - self.centers[None, None], axis=-1).argmin(axis=-1)
        for cell, k in self._index.items():
            nearest[cell] = k
        self._cell_index = nearest

    # ------------------------------------------------------------------ construction helpers
    def _check_map(self) -> None:
        rows = self.maze_map
        if len(rows) < 3 or any(len(row) != len(rows[0]) for row in rows) or len(rows[0]) < 3:
            raise ValueError("A maze map must be a rectangular list of at least 3 rows of at least 3 cells.")
        for i, row in enumerate(rows):
            for j, cell in enumerate(row):
                if isinstance(cell, (bool, np.bool_)) or (cell not in (0, 1) and cell != RESET):
                    raise ValueError(
                        f"Maze cell ({i}, {j}) is {cell!r}: use 1 (wall), 0 (free) or 'r' (hardest-task start). "
                        "gymnasium-robotics' 'g' and 'c' cells are not used: tasks are drawn by the task distribution."
                    )
                border = i in (0, len(rows) - 1) or j in (0, len(row) - 1)
                if border and cell != 1:
                    raise ValueError(f"The border of a maze map must be walls, cell ({i}, {j}) is {cell!r}.")

    def _bfs(self, u: int) -> None:
        self.distances[u, u] = 0
        queue = deque([self.free_cells[u]])
        while queue:
            i, j = queue.popleft()
            k = self._index[(i, j)]
            for di, dj in _MOVES:
                neighbour = (i + di, j + dj)
                m = self._index.get(neighbour)
                if m is not None and self.distances[u, m] < 0:
                    self.distances[u, m] = self.distances[u, k] + 1
                    self._parents[u, m] = k
                    queue.append(neighbour)

    # ------------------------------------------------------------------ geometry
    @property
    def gym_maze_map(self) -> list[list[int]]:
        """The map for gymnasium-robotics: ``"r"`` becomes ``0``, so every free cell can hold a start or a goal."""
        return [[1 if cell == 1 else 0 for cell in row] for row in self.maze_map]

    def cell_to_xy(self, cell: Sequence[int]) -> np.ndarray:
        """World xy of the centre of cell ``(row, col)`` (gymnasium-robotics' ``cell_rowcol_to_xy``)."""
        x = (cell[1] + 0.5) * self.cell_size - self.x_map_center
        y = self.y_map_center - (cell[0] + 0.5) * self.cell_size
        return np.array([x, y], dtype=np.float64)

    def xy_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """
        Cells ``(row, col)`` containing world positions (gymnasium-robotics' ``cell_xy_to_rowcol``, vectorised).

        :param xy: positions, shape (..., 2)
        :return: integer cells, shape (..., 2), clipped to the grid
        """
        xy = np.asarray(xy, dtype=np.float64)
        rows = np.floor((self.y_map_center - xy[..., 1]) / self.cell_size).astype(np.int64)
        cols = np.floor((xy[..., 0] + self.x_map_center) / self.cell_size).astype(np.int64)
        return np.stack([np.clip(rows, 0, self.n_rows - 1), np.clip(cols, 0, self.n_cols - 1)], axis=-1)

    def free_cell_index(self, xy: np.ndarray) -> np.ndarray:
        """Index into :attr:`free_cells` of the cell of each position (a wall cell maps to the free cell of nearest centre)."""
        cells = self.xy_to_cell(xy)
        return self._cell_index[cells[..., 0], cells[..., 1]]

    # ------------------------------------------------------------------ shortest paths
    def distance(self, a: Sequence[int], b: Sequence[int]) -> int:
        """Shortest-path length in cells (4-connected moves) between free cells ``a`` and ``b``."""
        return int(self.distances[self._free(a), self._free(b)])

    def shortest_path(self, a: Sequence[int], b: Sequence[int]) -> list[tuple[int, int]]:
        """
        Cells of a shortest path from free cell ``a`` to free cell ``b``, both included.

        Among equally short paths, the one found by BFS from ``a`` with the neighbour order up, down,
        left, right (the paper's four mazes have a unique shortest path between any two cells).
        """
        u, v = self._free(a), self._free(b)
        path = [v]
        while path[-1] != u:
            path.append(int(self._parents[u, path[-1]]))
        return [self.free_cells[k] for k in reversed(path)]

    def _free(self, cell: Sequence[int]) -> int:
        key = (int(cell[0]), int(cell[1]))
        if key not in self._index:
            raise ValueError(f"Cell {key} is not a free cell of the maze.")
        return self._index[key]

    def oracle_xy(self, xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        """
        World xy of the oracle subgoal: the midpoint of the shortest path between the cells of ``xy`` and ``goal_xy``.

        With the path c_0 (cell of ``xy``), ..., c_L (cell of ``goal_xy``), the midpoint is the centre of
        c_{L/2} for even L (c_0's centre when both are in one cell) and, for odd L, the midpoint of
        the centres of c_{(L-1)/2} and c_{(L+1)/2}, i.e. the centre of the edge they share.

        :param xy: positions, shape (..., 2)
        :param goal_xy: goal positions, shape (..., 2) (broadcast against ``xy``)
        :return: subgoal positions, shape (..., 2)
        """
        return self.midpoints[self.free_cell_index(xy), self.free_cell_index(goal_xy)]

    # ------------------------------------------------------------------ tasks
    def task_pairs(self, task: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
        """
        All (start cell, goal cell) pairs of a task distribution; tasks are drawn uniformly among them.

        :param task: one of :data:`TASKS`
        """
        if task not in TASKS:
            raise ValueError(f"Unknown task {task!r}: expected one of {TASKS}.")
        if task == "hardest":
            return [self.hardest_task]
        if task in ("same_side", "cross_side") and not self.sides:
            raise ValueError(
                f"Task {task!r} needs the maze's sides: only the U-maze has them (paper Fig. 8), got maze {self.name!r}."
            )
        pairs = [(a, b) for a in self.free_cells for b in self.free_cells if a != b]
        if task == "same_side":
            return [(a, b) for a, b in pairs if self.same_side(a, b)]
        if task == "cross_side":
            return [(a, b) for a, b in pairs if self.crosses(a, b)]
        if task == "stitch":
            return [(a, b) for a, b in pairs if self.distance(a, b) <= STITCH_CELLS]
        if task == "far":
            return [(a, b) for a, b in pairs if self.distance(a, b) > STITCH_CELLS]
        return pairs

    def has_tasks(self, task: str) -> bool:
        """
        Whether a task distribution exists on this maze: same-side / cross-side tasks need sides, far tasks
        a pair of cells more than :data:`STITCH_CELLS` apart.

        :param task: one of :data:`TASKS`
        """
        if task not in TASKS:
            raise ValueError(f"Unknown task {task!r}: expected one of {TASKS}.")
        if task in ("same_side", "cross_side"):
            return bool(self.sides)
        if task == "far":
            return int(self.distances.max()) > STITCH_CELLS
        return True

    # ------------------------------------------------------------------ scripted controller
    def waypoint(self, xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        """
        Next target of a waypoint controller along the shortest path from ``xy`` to ``goal_xy``.

        :param xy: the agent's position, shape (2,)
        :param goal_xy: the goal position, shape (2,)
        :return: the centre of the next cell on the shortest path between their cells, or ``goal_xy``
            itself once the agent is in the goal's cell
        """
        start, goal = (tuple(int(c) for c in self.xy_to_cell(point)) for point in (xy, goal_xy))
        path = self.shortest_path(start, goal)
        return np.asarray(goal_xy, dtype=np.float64).copy() if len(path) == 1 else self.cell_to_xy(path[1])

    def same_side(self, a: Sequence[int], b: Sequence[int]) -> bool:
        """Whether cells ``a`` and ``b`` lie on a common side."""
        a, b = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
        return any(a in side and b in side for side in self.sides)

    def crosses(self, a: Sequence[int], b: Sequence[int]) -> bool:
        """Whether a task between cells ``a`` and ``b`` is cross-side: they lie on different sides and share none."""
        a, b = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
        on_a = [k for k, side in enumerate(self.sides) if a in side]
        on_b = [k for k, side in enumerate(self.sides) if b in side]
        return bool(on_a) and bool(on_b) and not self.same_side(a, b)
