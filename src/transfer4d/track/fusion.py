"""Fusion: grow the tracked model with the surface that later frames see (canonical model growth).

The model starts as the source frame's depth mesh in its own (canonical) space. After a frame is fitted, its
object depth that the warped model does not explain is *new surface*:

1. **Unexplained pixels** (``unexplained_pixels``): a depth point farther than ``gap_m`` from every warped model
   vertex, or whose nearest one faces the other way (the back of an ear, the other flank after a turn). A binary
   opening removes the one-pixel slivers that a fit's small misalignment leaves along silhouette edges.
2. **New patch** (``new_patch``): the frame's own depth mesh (``build_depth_mesh`` on the whole mask), cut to
   the faces with at least one unexplained vertex; pieces under ``min_pixels`` vertices are dropped. Faces that
   mix new and explained vertices *stitch* the patch to the model: an explained vertex stands for its nearest
   warped model vertex, so the grown mesh stays one surface, with no crack for the skeleton to fall through.
   A piece must be stitched along a border (``border_factor``), not at a point or not at all (across a depth
   step from the model): such a piece is held by almost nothing and drifts.
3. **Back to canonical space**: each new vertex is attached rigidly to an *anchor*, the model vertex reached
   first along the frame's depth mesh (one multi-source Dijkstra from the explained vertices; a piece that
   touches no explained vertex takes its Euclidean nearest): x_c = R_a(t)ᵀ (p − t_a(t)), with (R_a, t_a) the
   rigid motion of the anchor's neighbourhood from canonical space into frame t (``anchor_motion``). The surface
   is taken from one frame, in one piece, so nothing is seen twice: what the model now holds is explained in the
   next frame.
4. **Graph extension** (``extend_graph``): new nodes cover the new vertices (farthest-point σ-coverage per
   piece), cells and node edges follow the new mesh as for the source graph, stitch edges link new cells to
   the anchors' nodes (≤ ``max_neighbours`` per node kept, but every piece keeps its shortest link), and new
   vertices are skinned to ≤ 4 nodes among their cell's node and its neighbours.
5. **Earlier frames** (``attached_node_transforms``): a new node moves rigidly with its anchor in every frame
   already fitted, R_n(f) = R_a(f), T_n(f) = R_a(f) g_n + t_a(f) − g_n, so every model vertex has a position in
   every frame and frame t itself is reproduced.

Why surfaces taken whole from one frame, not a TSDF or surfels: the model must be a mesh with a graph at every
frame (the next frame is registered with it), a TSDF of a thin, partial, deforming surface would need a
canonical volume remeshed each frame, and surfels need several frames before they can be meshed. A patch from
one frame is already a clean depth mesh; only its border needs stitching.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, binary_opening, label
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from transfer4d.errors import InputError
from transfer4d.kinematics import kabsch
from transfer4d.track.deformation_graph import (
    DeformationGraph,
    deform_points,
    deform_points_and_normals,
    geodesic_cells,
    mesh_edge_graph,
    skin_to_cells,
)
from transfer4d.track.depth_mesh import DepthMesh, build_depth_mesh
from transfer4d.track.kernels import pixels
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

MIN_BORDER = 6  # fewest model vertices a new piece must be stitched to
SAMPLE = 16384  # model vertices the per-frame tests look at
FULL_RESOLUTION_PIXELS = 20000  # larger frames are tested at every second pixel (``unexplained_pixels``)
STITCH_BAND_PX = 8  # explained pixels around the new pieces that their frame mesh keeps
ANCHOR_NEIGHBOURS = 64  # model vertices in an anchor's rigid fit: a few centimetres of surface at depth density

__all__ = [
    "FusionSettings",
    "Growth",
    "Model",
    "attached_node_transforms",
    "anchor_motion",
    "extend_graph",
    "grow_model",
    "new_patch",
    "unexplained_pixels",
]


@dataclass(frozen=True)
class FusionSettings:
    """Options of model growth (metres, pixels).

    gap_m        : a depth point farther than this from the warped model is not explained by it
    min_pixels   : smallest new piece (vertices) worth adding …
    min_share    : … and at least this share of the source mesh's vertices (the piece must be worth a rebuild of
                   the solver's sparsity pattern; a sliver holds too little data to be tracked)
    min_explained: grow only when the model explains at least this share of the frame's object pixels (a lost
                   fit leaves most of them unexplained and would add a second copy of the body)
    open_px      : iterations of the binary opening of the unexplained mask
    max_growth   : the model stops growing at (1 + max_growth) × the source mesh's vertices
    border_factor: a new piece of n vertices must be stitched to at least max(6, border_factor √n) model vertices
                   (``new_patch``)
    misfit_share : a piece of new surface is dropped when more than this share of it lies beside model surface
                   the frame contradicts (``misfit_pieces``: a limb the fit left off its place)
    """

    gap_m: float = 0.03
    min_pixels: int = 30
    min_share: float = 0.01
    min_explained: float = 0.5
    open_px: int = 2
    max_growth: float = 2.0
    misfit_share: float = 0.3
    border_factor: float = 0.5

    def __post_init__(self):
        if not self.gap_m > 0:
            raise InputError(f"--fusion-gap must be > 0 m, got {self.gap_m}")
        if isinstance(self.min_pixels, bool) or int(self.min_pixels) < 1:
            raise InputError(f"fusion min_pixels must be ≥ 1, got {self.min_pixels}")
        if not 0 <= self.min_share <= 1:
            raise InputError(f"fusion min_share must be in [0, 1], got {self.min_share}")
        if not 0 <= self.min_explained <= 1:
            raise InputError(f"fusion min_explained must be in [0, 1], got {self.min_explained}")
        if isinstance(self.open_px, bool) or int(self.open_px) < 0:
            raise InputError(f"fusion open_px must be ≥ 0, got {self.open_px}")
        if not 0 <= self.misfit_share <= 1:
            raise InputError(f"fusion misfit_share must be in [0, 1], got {self.misfit_share}")
        if not self.max_growth >= 0:
            raise InputError(f"fusion max_growth must be ≥ 0, got {self.max_growth}")


@dataclass(frozen=True)
class Model:
    """The tracked model in canonical space (the source frame's camera frame).

    mesh        : DepthMesh — vertices (V, 3), faces, normals (V, 3); vertex_pixel (V, 2) is the source-frame
                  pixel, −1 for vertices added later
    graph       : DeformationGraph over ``mesh.vertices``
    first_seen  : (V,) int64 — the frame in which each vertex entered the model
    first_pixel : (V, 2) int64 — its pixel (row, column) in that frame
    """

    mesh: DepthMesh
    graph: DeformationGraph
    first_seen: np.ndarray
    first_pixel: np.ndarray

    @classmethod
    def from_source(cls, mesh: DepthMesh, graph: DeformationGraph, source_frame: int) -> Model:
        V = mesh.num_vertices
        return cls(mesh, graph, np.full(V, source_frame, dtype=np.int64), mesh.vertex_pixel.copy())

    @property
    def num_vertices(self) -> int:
        return self.mesh.num_vertices


@dataclass(frozen=True)
class Growth:
    """One growth step: the grown model and how the old arrays extend.

    model           : the grown Model (old vertices and nodes first, in their old order)
    node_anchor     : (Nn,) int64 — for each new node, its anchor model vertex (an old one)
    explained_share : share of the frame's object pixels the model explained before growing
    """

    model: Model
    node_anchor: np.ndarray
    explained_share: float


def anchor_motion(
    anchors: np.ndarray,
    canonical: np.ndarray,
    positions: np.ndarray,
    *,
    frames: np.ndarray | None = None,
    neighbours: int = ANCHOR_NEIGHBOURS,
) -> tuple[np.ndarray, np.ndarray]:
    """The rigid motion of each anchor's neighbourhood (its ``neighbours`` nearest model vertices in canonical
    space) from canonical space to one or many frames: a Kabsch fit, not the anchor's own node rotations, which
    are weakly held where the new surface attaches (the edge of what the model saw).

    anchors   : (A,) model vertex ids; canonical : (V, 3)
    positions : (V, 3) tracked model vertices in one frame, or (T, V, 3) with ``frames`` (F,) the frames to fit
                (only the neighbourhoods are read: no (F, V, 3) copy)
    returns   : R (A, 3, 3), t (A, 3) — or (F, A, 3, 3), (F, A, 3) — with x_frame ≈ R x_canonical + t
    """
    k = min(neighbours, canonical.shape[0])
    _, nbhd = cKDTree(canonical).query(canonical[anchors], k=k)
    nbhd = nbhd.reshape(len(anchors), k)
    if frames is None:
        return kabsch(canonical[nbhd], positions[nbhd])
    moved = positions[frames[:, None], nbhd.ravel()[None, :]].reshape(len(frames), len(anchors), k, 3)
    return kabsch(np.broadcast_to(canonical[nbhd], moved.shape), moved)


def unexplained_pixels(
    target: TargetFrame, moved: np.ndarray, moved_normals: np.ndarray, settings: FusionSettings, *, tree=None
) -> np.ndarray:
    """Object pixels of a frame that the warped model does not explain (module docstring, step 1).

    A frame of more than ``FULL_RESOLUTION_PIXELS`` object pixels is tested on every second pixel of every second
    row (pieces worth adding are ≥ 1% of the source mesh, far above a 2 × 2 block) and the answer spread to the
    block: the test runs on every frame, and this quarters its k-d tree queries.

    target        : the frame (its points (M, 3), normals, pixel grid)
    moved         : (V, 3) model vertices warped into the frame, metres
    moved_normals : (V, 3) their unit normals
    tree          : a cKDTree over ``moved``, if the caller has one
    returns       : (H, W) bool
    """
    H, W = target.valid.shape
    if target.points.shape[0] == 0 or moved.shape[0] == 0:
        return np.zeros((H, W), dtype=bool)
    step = 2 if target.points.shape[0] > FULL_RESOLUTION_PIXELS else 1
    on = target.pixel_index >= 0
    rows, cols = np.nonzero(on[::step, ::step])
    points = target.pixel_index[rows * step, cols * step]
    tree = cKDTree(moved) if tree is None else tree
    distance, nearest = tree.query(target.points[points], k=1, distance_upper_bound=settings.gap_m)
    far = ~np.isfinite(distance)
    near = np.where(far, 0, nearest)
    other_side = np.einsum("ij,ij->i", moved_normals[near], target.normals[points]) < 0.0
    coarse = np.zeros(on[::step, ::step].shape, dtype=bool)
    coarse[rows, cols] = far | other_side
    if settings.open_px > 0:
        coarse = binary_opening(coarse, iterations=max(1, settings.open_px // step))
    if step == 1:
        return coarse
    return np.repeat(np.repeat(coarse, step, axis=0), step, axis=1)[:H, :W] & on


def misfit_pieces(
    unexplained: np.ndarray, target: TargetFrame, moved: np.ndarray, moved_normals: np.ndarray, settings: FusionSettings
) -> np.ndarray:
    """The unexplained pixels that lie beside model surface the frame contradicts (module docstring, step 1).

    A limb the fit left a few centimetres off leaves two traces: its real pixels are unexplained, and its model
    vertices are seen where the frame shows no object, or background behind them (*unsupported*). Adding the
    first as new surface would give the body a second limb. Surface that is really new is unexplained beside
    model surface that lies on the data. A piece of the unexplained mask is a misfit when more than
    ``misfit_share`` of its pixels lie within twice ``gap_m`` (in pixels at the model's depth) of unsupported
    model pixels.

    unexplained : (H, W) bool; moved, moved_normals : (V, 3) the warped model
    returns     : (H, W) bool — the pixels of the misfit pieces
    """
    H, W = unexplained.shape
    row, col, z = pixels(moved, target.K)
    facing = np.einsum("ij,ij->i", moved_normals, moved) < 0
    inside = facing & (row >= 0) & (row < H) & (col >= 0) & (col < W)
    row, col, z = row[inside], col[inside], z[inside]
    index = row * W + col
    front = np.full(H * W, np.inf)
    np.minimum.at(front, index, z)
    seen = z <= front[index] + settings.gap_m  # not behind other parts of the model
    point = target.pixel_index.reshape(-1)[index]
    data = np.where(point >= 0, target.points[np.maximum(point, 0), 2], 0.0)
    # off the silhouette, or floating in front of the depth there (depth in front of it hides it: no evidence)
    off = ~target.mask.reshape(-1)[index] | ((data > 0) & (data - z > settings.gap_m))
    unsupported = np.zeros(H * W, dtype=bool)
    unsupported[index[seen & off]] = True
    unsupported = unsupported.reshape(H, W)
    if not unsupported.any():
        return np.zeros((H, W), dtype=bool)
    reach = int(np.ceil(2.0 * settings.gap_m * target.K[0, 0] / max(float(np.median(z)), 1e-6)))
    near = binary_dilation(unsupported, iterations=max(reach, 1))
    labels, count = label(unexplained)
    size = np.bincount(labels.ravel(), minlength=count + 1)
    close = np.bincount(labels[near].ravel(), minlength=count + 1)
    misfit = close > settings.misfit_share * np.maximum(size, 1)
    misfit[0] = False
    return misfit[labels]


def new_patch(
    frame_mesh: DepthMesh,
    unexplained: np.ndarray,
    min_pixels: int,
    explained_model: np.ndarray,
    border_factor: float = 0.5,
    on_model: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The new part of a frame's depth mesh (module docstring, step 2).

    frame_mesh      : the frame's depth mesh over its whole object mask
    unexplained     : (H, W) bool
    min_pixels      : smallest piece (vertices)
    explained_model : (Vf,) int64 — the model vertex each explained frame-mesh vertex stands for
    border_factor   : a piece of n vertices must be stitched to ≥ max(MIN_BORDER, border_factor √n) model vertices
    on_model        : (Vf,) bool — the frame-mesh vertices that lie on the model (within ``gap_m`` of it); only
                      these may stitch (None: every vertex not unexplained)
    returns         : is_new (Vf,) bool — the frame-mesh vertices to add; faces (F', 3) int64 — frame-mesh faces
                      with at least one new vertex (the others stitch to the model)
    """
    pixel_new = unexplained[frame_mesh.vertex_pixel[:, 0], frame_mesh.vertex_pixel[:, 1]]
    faces = frame_mesh.faces
    new_faces = faces[pixel_new[faces].all(axis=1)]
    Vf = frame_mesh.num_vertices
    is_new = np.zeros(Vf, dtype=bool)
    if new_faces.shape[0] == 0:
        return is_new, np.zeros((0, 3), dtype=np.int64)
    graph, _ = mesh_edge_graph(frame_mesh.vertices, new_faces)
    _, label = connected_components(graph, directed=False)
    in_face = np.zeros(Vf, dtype=bool)
    in_face[new_faces.ravel()] = True
    sizes = np.bincount(label[in_face], minlength=label.max() + 1)
    is_new = in_face & (sizes[label] >= min_pixels)
    # a face may stitch a new vertex only to vertices on the model (not to a dropped piece's, nor to pixels of a
    # misfit piece, whose nearest model vertex can be 30 cm away)
    usable = is_new | (~pixel_new if on_model is None else on_model)
    touching = faces[is_new[faces].any(axis=1) & usable[faces].all(axis=1)]
    # a piece must hang on the model along a border, not at a point: a far leg seen below the belly touched it at
    # 2-4 model vertices and drifted off by 6-10 cm, a flank turning into view joins along 12-34; a piece held by
    # nothing (across a depth step: a piece the source mesh dropped by ``min_component_fraction``) drifts too
    stitch = touching[~is_new[touching].all(axis=1)]
    corner_new = is_new[stitch]
    piece = label[stitch[np.arange(stitch.shape[0]), np.argmax(corner_new, axis=1)]]
    model_vertex = np.where(corner_new, -1, explained_model[stitch])
    pairs = np.unique(np.stack([np.repeat(piece, 3), model_vertex.ravel()], axis=1), axis=0)
    pairs = pairs[pairs[:, 1] >= 0]
    border = np.bincount(pairs[:, 0], minlength=sizes.size)
    held = border >= np.maximum(MIN_BORDER, border_factor * np.sqrt(sizes))
    is_new &= held[label]
    touching = touching[is_new[touching].any(axis=1)]
    return is_new, touching


def _anchors(frame_mesh: DepthMesh, is_new: np.ndarray, explained_model: np.ndarray, moved: np.ndarray):
    """The anchor model vertex of every new frame-mesh vertex (module docstring, step 3).

    explained_model : (Vf,) int64 — for explained frame-mesh vertices their nearest warped model vertex
    returns         : (n_new,) int64 model vertex ids, in the order of ``np.flatnonzero(is_new)``
    """
    new_ids = np.flatnonzero(is_new)
    explained_ids = np.flatnonzero(~is_new)
    anchor = np.full(new_ids.size, -1, dtype=np.int64)
    if explained_ids.size:
        graph, _ = mesh_edge_graph(frame_mesh.vertices, frame_mesh.faces)
        dist, _, source = dijkstra(
            graph, directed=False, indices=explained_ids, min_only=True, return_predecessors=True
        )
        reached = np.isfinite(dist[new_ids])
        anchor[reached] = explained_model[source[new_ids[reached]]]
    lone = anchor < 0
    if lone.any():
        _, anchor[lone] = cKDTree(moved).query(frame_mesh.vertices[new_ids[lone]], k=1)
    return anchor


def extend_graph(
    graph: DeformationGraph,
    new_vertices: np.ndarray,
    new_faces: np.ndarray,
    links: np.ndarray,
    *,
    first_vertex: int,
    max_neighbours: int = 8,
) -> tuple[DeformationGraph, np.ndarray]:
    """Add nodes, edges and skinning for new model vertices (module docstring, step 4).

    graph        : the model's graph (vertices 0 … first_vertex − 1)
    new_vertices : (n, 3) canonical positions of the new vertices (model ids first_vertex …)
    new_faces    : (F, 3) faces among the new vertices only, local ids 0 … n − 1
    links        : (L, 2) int64 — (new local id, old model vertex) pairs joined by a stitch edge
    returns      : the extended graph (old nodes first, unchanged) and node_vertex_local (Nn,) — the local id of
                   the new vertex each new node sits on
    """
    sigma = graph.sigma_m
    N_old = graph.num_nodes
    n = new_vertices.shape[0]
    if new_faces.size:
        patch_graph, patch_edges = mesh_edge_graph(new_vertices, new_faces)
    else:  # vertices in no face: each a piece of its own
        patch_graph, patch_edges = csr_matrix((n, n)), np.zeros((0, 2), dtype=np.int64)
    node_local, local_cell, comp = geodesic_cells(new_vertices, patch_graph, sigma)
    Nn = node_local.size
    cell = local_cell + N_old  # global node id of each new vertex's cell
    # candidate edges: touching new cells, and new cells stitched to an old vertex's nearest node
    inner = np.sort(cell[patch_edges], axis=1) if patch_edges.size else np.zeros((0, 2), dtype=np.int64)
    outer = (
        np.stack([graph.vertex_nodes[links[:, 1], 0], cell[links[:, 0]]], axis=1)
        if links.size
        else np.zeros((0, 2), dtype=np.int64)
    )
    candidates = np.unique(np.concatenate([inner, outer]), axis=0)
    candidates = candidates[candidates[:, 0] != candidates[:, 1]]
    node_positions = np.concatenate([graph.node_positions, new_vertices[node_local]])
    new_edges = _capped_edges(candidates, graph.node_edges, node_positions, N_old, comp[node_local], max_neighbours)
    log.debug(
        "graph extension: %d new nodes, %d edges (%d to old nodes; %d candidates)",
        Nn,
        new_edges.shape[0],
        int((new_edges[:, 0] < N_old).sum()),
        candidates.shape[0],
    )
    node_edges = np.concatenate([graph.node_edges, new_edges]).astype(np.int64)
    vertex_nodes, vertex_weights = skin_to_cells(new_vertices, cell, node_positions, node_edges, sigma)
    extended = DeformationGraph(
        node_positions=node_positions,
        node_edges=node_edges,
        vertex_nodes=np.concatenate([graph.vertex_nodes, vertex_nodes]),
        vertex_weights=np.concatenate([graph.vertex_weights, vertex_weights]),
        node_vertex=np.concatenate([graph.node_vertex, first_vertex + node_local]),
        sigma_m=sigma,
        edge_weights=np.r_[graph.arap_weights, np.ones(new_edges.shape[0])],
    )
    return extended, node_local


def _capped_edges(candidates, old_edges, node_positions, N_old, node_piece, max_neighbours):
    """The candidate edges (i < j; j a new node) kept under the ≤ ``max_neighbours`` rule, the shortest first;
    a piece of new nodes whose every link to the old graph was dropped keeps its shortest one."""
    N = node_positions.shape[0]
    degree = np.bincount(old_edges.ravel(), minlength=N) if old_edges.size else np.zeros(N, dtype=np.int64)
    length = np.linalg.norm(node_positions[candidates[:, 0]] - node_positions[candidates[:, 1]], axis=1)
    keep = np.zeros(candidates.shape[0], dtype=bool)
    for e in np.argsort(length, kind="stable"):  # a few hundred edges per growth step: a loop is fine here
        i, j = candidates[e]
        # an old node at its cap still takes links (up to twice the cap): the links are all that hold a new
        # piece to the body, and a piece held by one edge turns on its own while the unseen old side stays
        cap_i = max_neighbours if i >= N_old else 2 * max_neighbours
        if degree[i] < cap_i and degree[j] < max_neighbours:
            keep[e] = True
            degree[i] += 1
            degree[j] += 1
    links = candidates[:, 0] < N_old
    for piece in np.unique(node_piece):
        in_piece = links & (node_piece[np.maximum(candidates[:, 1] - N_old, 0)] == piece)
        if in_piece.any() and not (keep & in_piece).any():
            keep[np.flatnonzero(in_piece)[np.argmin(length[in_piece])]] = True
    return candidates[keep]


def attached_node_transforms(
    node_positions: np.ndarray, node_anchor: np.ndarray, anchor_R: np.ndarray, anchor_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Transforms of new nodes that move rigidly with their anchors (module docstring, step 5): node n maps
    x ↦ R_a (x − g_n) + R_a g_n + t_a, i.e. R_n = R_a and T_n = R_a g_n + t_a − g_n.

    node_positions : (Nn, 3) canonical node positions g_n
    node_anchor    : (Nn,) index into the anchor arrays
    anchor_R       : (F, A, 3, 3), anchor_t : (F, A, 3) — ``anchor_motion`` in each frame
    returns        : R (F, Nn, 3, 3), T (F, Nn, 3)
    """
    R = anchor_R[:, node_anchor]
    T = np.einsum("fnab,nb->fna", R, node_positions) + anchor_t[:, node_anchor] - node_positions
    return R, T


def grow_model(
    model: Model,
    t: int,
    target: TargetFrame,
    depth_m: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    *,
    settings: FusionSettings,
    max_edge_m: float,
    source_vertices: int,
) -> Growth | None:
    """Grow the model with frame ``t``'s unexplained surface (module docstring), or None when there is none
    worth adding (too little, the fit explains too little of the frame, or the model is at its size cap).

    target       : frame t (its object points and mask)
    depth_m      : (H, W) frame t's depth, metres
    rotations    : (N, 3, 3), translations (N, 3): the model's fitted node transforms at frame t
    """
    if model.num_vertices >= (1.0 + settings.max_growth) * source_vertices:
        return None
    g, m = model.graph, model.mesh
    # the tests run on every frame: a regular subsample of the model (≤ SAMPLE vertices, a few millimetres apart,
    # far below ``gap_m``) answers them at a fraction of the cost
    sample = np.arange(0, m.num_vertices, max(1, m.num_vertices // SAMPLE))
    moved_s, normals_s = deform_points_and_normals(
        m.vertices[sample],
        m.normals[sample],
        g.vertex_nodes[sample],
        g.vertex_weights[sample],
        g.node_positions,
        rotations,
        translations,
    )
    smallest = max(settings.min_pixels, int(settings.min_share * source_vertices))
    tree = cKDTree(moved_s)
    unexplained = unexplained_pixels(target, moved_s, normals_s, settings, tree=tree)
    object_pixels = int(np.count_nonzero(target.pixel_index >= 0))
    explained_share = 1.0 - np.count_nonzero(unexplained) / max(object_pixels, 1)
    if np.count_nonzero(unexplained) < smallest or explained_share < settings.min_explained:
        return None
    unexplained &= ~misfit_pieces(unexplained, target, moved_s, normals_s, settings)
    if np.count_nonzero(unexplained) < smallest:
        return None
    # the frame's depth mesh around the new pieces only: a band wide enough to stitch them and find their anchors
    band = binary_dilation(unexplained, iterations=STITCH_BAND_PX) & target.mask
    try:
        frame_mesh = build_depth_mesh(depth_m, band, target.K, max_edge_m=max_edge_m, min_component_vertices=1)
    except InputError:
        return None
    moved = deform_points(m.vertices, g.vertex_nodes, g.vertex_weights, g.node_positions, rotations, translations)
    distance, nearest = tree.query(frame_mesh.vertices, k=1)
    explained_model = sample[nearest]
    is_new, faces = new_patch(
        frame_mesh, unexplained, smallest, explained_model, settings.border_factor, on_model=distance < settings.gap_m
    )
    if not is_new.any():
        return None
    new_ids = np.flatnonzero(is_new)
    anchor = _anchors(frame_mesh, is_new, explained_model, moved)
    anchors, which = np.unique(anchor, return_inverse=True)
    R_a, t_a = anchor_motion(anchors, m.vertices, moved)
    R_a, t_a = R_a[which], t_a[which]
    p = frame_mesh.vertices[new_ids]
    canonical = np.einsum("nba,nb->na", R_a, p - t_a)  # Rᵀ (p − t)
    canonical_normals = np.einsum("nba,nb->na", R_a, frame_mesh.normals[new_ids])
    V_old = model.num_vertices
    # frame-mesh ids → model ids: new vertices are appended, explained ones stand for their nearest model vertex
    to_model = explained_model.copy()
    to_model[new_ids] = V_old + np.arange(new_ids.size)
    faces_model = to_model[faces]
    distinct = (
        (faces_model[:, 0] != faces_model[:, 1])
        & (faces_model[:, 1] != faces_model[:, 2])
        & (faces_model[:, 0] != faces_model[:, 2])
    )
    faces_model = faces_model[distinct]
    inner = (faces_model >= V_old).all(axis=1)
    local_faces = faces_model[inner] - V_old
    mixed = faces_model[~inner]
    pairs = np.concatenate([mixed[:, [0, 1]], mixed[:, [1, 2]], mixed[:, [2, 0]]])
    is_link = (pairs[:, 0] >= V_old) != (pairs[:, 1] >= V_old)
    pairs = np.sort(pairs[is_link], axis=1)  # (old, new)
    links = np.unique(np.stack([pairs[:, 1] - V_old, pairs[:, 0]], axis=1), axis=0)
    log.debug("frame %d: %d new vertices, %d stitch links to %d model vertices", t, new_ids.size, len(links),
              np.unique(links[:, 1]).size)  # fmt: skip
    graph, node_local = extend_graph(g, canonical, local_faces, links, first_vertex=V_old)
    mesh = DepthMesh(
        vertices=np.concatenate([m.vertices, canonical]),
        faces=np.concatenate([m.faces, faces_model]),
        normals=np.concatenate([m.normals, canonical_normals]),
        vertex_pixel=np.concatenate([m.vertex_pixel, np.full((new_ids.size, 2), -1, dtype=np.int64)]),
    )
    grown = Model(
        mesh=mesh,
        graph=graph,
        first_seen=np.concatenate([model.first_seen, np.full(new_ids.size, t, dtype=np.int64)]),
        first_pixel=np.concatenate([model.first_pixel, frame_mesh.vertex_pixel[new_ids]]),
    )
    log.info(
        "frame %d: model grown by %d vertices, %d nodes (%.0f%% of the object explained before)",
        t,
        new_ids.size,
        node_local.size,
        100 * explained_share,
    )
    return Growth(model=grown, node_anchor=anchor[node_local], explained_share=float(explained_share))


def extend_motion(
    growth: Growth,
    old: Model,
    rotations: np.ndarray,
    translations: np.ndarray,
    trajectory: np.ndarray,
    fitted: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Node transforms and trajectory of the grown model in every frame: new nodes attached to their anchors in
    the frames already fitted (identity and zeros in the others, which are written when they are fitted).

    rotations (T, N, 3, 3), translations (T, N, 3), trajectory (T, V, 3): the old model's; fitted (T,) bool
    returns the grown model's (T, N', 3, 3), (T, N', 3), (T, V', 3)
    """
    N_old, V_old = old.graph.num_nodes, old.num_vertices
    g = growth.model.graph
    anchors, node_anchor = np.unique(growth.node_anchor, return_inverse=True)
    frames = np.flatnonzero(fitted)  # the others hold no positions yet
    R_a, t_a = anchor_motion(anchors, old.mesh.vertices, trajectory, frames=frames)
    Nn = g.num_nodes - N_old
    R_new = np.tile(np.eye(3), (trajectory.shape[0], Nn, 1, 1))
    T_new = np.zeros((trajectory.shape[0], Nn, 3))
    R_new[frames], T_new[frames] = attached_node_transforms(g.node_positions[N_old:], node_anchor, R_a, t_a)
    R = np.concatenate([rotations, R_new], axis=1)
    T = np.concatenate([translations, T_new], axis=1)
    new_vertices = growth.model.mesh.vertices[V_old:]
    nodes, weights = g.vertex_nodes[V_old:], g.vertex_weights[V_old:]
    added = np.zeros((trajectory.shape[0], new_vertices.shape[0], 3), dtype=trajectory.dtype)
    for f in frames:  # once per fitted frame: each call is vectorised over the new vertices
        added[f] = deform_points(new_vertices, nodes, weights, g.node_positions, R[f], T[f])
    return R, T, np.concatenate([trajectory, added], axis=1)
