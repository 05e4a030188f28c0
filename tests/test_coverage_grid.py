"""The coverage as grid cells (``sharing: lean``, issue 14: coverage_grid.py), against
brute-force references: cells tested centre by centre, sets of cells, the rectangles
on the wire decoded cell by cell."""

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon, box

from maslam_robot.coverage import PackedPieces, serialise_pieces
from maslam_robot.coverage_grid import (
    GridCoverage,
    band_rings,
    bands_of,
    cells_of,
    opened,
    runs_of,
)

C = 0.25


def as_set(cells):
    return {tuple(c) for c in np.asarray(cells).reshape(-1, 2).tolist()}


def brute_cells(g, cell=C):
    """Every cell of a wide box whose centre lies in g (one point test each)."""
    x0, y0, x1, y1 = g.bounds
    out = set()
    for i in range(int(np.floor(x0 / cell)) - 2, int(np.ceil(x1 / cell)) + 2):
        for j in range(int(np.floor(y0 / cell)) - 2, int(np.ceil(y1 / cell)) + 2):
            if g.contains(Point((i + 0.5) * cell, (j + 0.5) * cell)):
                out.add((i, j))
    return out


def shapes():
    rng = np.random.default_rng(3)
    out = [Point(rng.uniform(-5, 5, 2)).buffer(rng.uniform(0.5, 3.0)) for _ in range(4)]
    out.append(Point(1, 1).buffer(3).difference(box(0, 0, 2, 5)))  # a hole cut in
    out.append(box(-2.1, 0.3, 1.7, 0.9))
    return out


@pytest.mark.parametrize("k", range(6))
def test_cells_of_an_area_are_the_cells_whose_centre_it_contains(k):
    g = shapes()[k]
    assert as_set(cells_of(g, C)) == brute_cells(g)


def test_cells_of_nothing_is_no_cell():
    assert len(cells_of(Polygon(), C)) == 0


def test_the_opening_keeps_every_cell_of_a_full_two_by_two_block_and_only_those():
    rng = np.random.default_rng(1)
    cells = np.unique(rng.integers(-6, 6, size=(90, 2)), axis=0)
    s = as_set(cells)
    expected = set()
    for i, j in s:
        for di in (0, -1):
            for dj in (0, -1):
                block = {(i + di + a, j + dj + b) for a in (0, 1) for b in (0, 1)}
                if block <= s:
                    expected.add((i, j))
    assert as_set(opened(cells)) == expected
    strip = np.array([[i, 0] for i in range(10)])  # one cell wide: dropped
    assert len(opened(strip)) == 0


def test_row_runs_cover_exactly_the_cells():
    rng = np.random.default_rng(2)
    cells = np.unique(rng.integers(-8, 8, size=(120, 2)), axis=0)
    runs = runs_of(cells)
    back = {(int(i) + a, int(j)) for i, j, n in runs.tolist() for a in range(n)}
    assert back == as_set(cells) and len(back) == len(cells)
    # maximal: no two runs of a row touch
    for (i, j, n), (i2, j2, _) in zip(runs.tolist(), runs[1:].tolist()):
        assert j2 != j or i2 > i + n


def by_source(pieces):
    """A reply's pieces joined per source (pieces_for gives one per chunk)."""
    out = {}
    for source, cells in pieces:
        out[source] = as_set(cells) | out.get(source, set())
    return out


def grid_with(pieces):
    g = GridCoverage(1, cell=C)
    for source, geometry in pieces:
        g.add_view(source, geometry)
    return g


def test_the_wire_gives_back_the_same_cells_moved_by_the_origin():
    g = grid_with([(2, shapes()[0]), (3, shapes()[4]), (3, box(8, 8, 9, 12))])
    version, pieces = g.pieces_for(9, -1)
    packed = g.serialise(pieces)
    # band polygons: 2 vertices a row run (and 5 to close), a ring each
    runs = sum(len(runs_of(c)) for _, c in pieces)
    assert len(packed.coords) // 2 == 2 * runs + 5 * len(packed.source_ids)
    receiver = GridCoverage(9, cell=C)
    for offset in ((0.0, 0.0), (2 * C, -3 * C)):  # whole cells: exactly the same cells
        got = dict(receiver.decode(packed, np.array(offset)))
        shift = tuple(np.rint(np.array(offset) / C).astype(int).tolist())
        for source, cells in by_source(pieces).items():
            assert as_set(got[source]) == {(i + shift[0], j + shift[1]) for i, j in cells}
    # a fraction of a cell: each band sampled between its rows' centre lines, so a cell
    # at a band's side may flip, no other
    offset = np.array([0.37, -1.91])
    got = dict(receiver.decode(packed, offset))
    for source, cells in by_source(pieces).items():
        cells = np.array(sorted(cells))
        moved = as_set(np.floor(((cells + 0.5) * C + offset) / C).astype(int))
        differ = as_set(got[source]) ^ moved
        edge = {(i + a, j + b) for i, j in moved for a in (-1, 0, 1) for b in (-1, 0, 1)}
        assert differ <= edge - {
            c
            for c in moved
            if all((c[0] + a, c[1] + b) in moved for a in (-1, 0, 1) for b in (-1, 0, 1))
        }
        assert len(differ) < 0.1 * len(moved)


def test_band_rings_are_simple_polygons_with_exactly_the_cells():
    rng = np.random.default_rng(7)
    cells = np.unique(rng.integers(-10, 10, size=(150, 2)), axis=0)  # ragged rows
    rings = band_rings(cells, C)
    polys = [Polygon(r) for r in rings]
    assert all(p.is_valid for p in polys)
    back = set().union(*(brute_cells(p) for p in polys))
    assert back == as_set(cells)
    assert sum(len(brute_cells(p)) for p in polys) == len(cells)  # bands are disjoint


def test_rectangles_of_whole_cells_are_decoded_centre_by_centre():
    runs = [(0, 0, 3), (5, 0, 1), (1, 1, 4)]
    rects = [box(i * C, j * C, (i + n) * C, (j + 1) * C) for i, j, n in runs]
    coords = np.concatenate(
        [
            np.array([[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]], [b[0], b[1]]])
            for b in (r.bounds for r in rects)
        ]
    )
    packed = PackedPieces(np.array([4, 4, 6]), np.arange(4), 5 * np.arange(4), coords.ravel())
    got = dict(GridCoverage(1, cell=C).decode(packed, np.array([0.3, 0.0])))
    cells = {4: [(0, 0), (1, 0), (2, 0), (5, 0)], 6: [(1, 1), (2, 1), (3, 1), (4, 1)]}
    for s, cs in cells.items():
        expected = {(int(np.floor(((i + 0.5) * C + 0.3) / C)), j) for i, j in cs}
        assert as_set(got[s]) == expected


def test_a_simplified_wire_costs_fewer_bytes_and_moves_only_cells_near_a_side():
    exact = grid_with([(2, Point(0, 0).buffer(5.0))])
    lossy = GridCoverage(1, cell=C, wire_tolerance=0.1)
    pieces = exact.pieces_for(9, -1)[1]
    a, b = exact.serialise(pieces), lossy.serialise(pieces)
    assert len(b.coords) < 0.6 * len(a.coords)
    cells = as_set(pieces[0][1])
    got = as_set(dict(lossy.decode(b))[2])
    assert len(got ^ cells) < 0.05 * len(cells)
    assert got ^ cells <= brute_cells(Point(0, 0).buffer(5.3)) - brute_cells(
        Point(0, 0).buffer(4.7)
    )


def test_a_frame_turned_moves_every_band_by_it():
    g = grid_with([(2, shapes()[1])])
    _, pieces = g.pieces_for(9, -1)
    frame = np.array([1.3, -0.4, 0.7])
    ((source, cells),) = GridCoverage(9, cell=C).decode(g.serialise(pieces), frame=frame)
    # the reference: the bands turned about the sender's origin, then moved
    bands = shapely.union_all([Polygon(r) for r in band_rings(pieces[0][1], C)])
    turned = shapely.affinity.rotate(bands, 0.7, origin=(0, 0), use_radians=True)
    moved = shapely.affinity.translate(turned, 1.3, -0.4)
    assert source == 2 and as_set(cells) == brute_cells(moved)
    assert abs(len(cells) - len(pieces[0][1])) < 0.05 * len(cells)


def test_polygons_from_a_sender_with_polygon_coverage_are_rasterised():
    piece = shapes()[5].union(shapes()[0])
    packed = serialise_pieces([(4, piece)])
    got = dict(GridCoverage(1, cell=C).decode(packed, np.array([0.5, 0.0])))
    assert as_set(got[4]) == brute_cells(shapely.affinity.translate(piece, 0.5, 0.0))


def test_inconsistent_arrays_are_refused():
    g = grid_with([(2, shapes()[0])])
    packed = g.serialise(g.pieces_for(9, -1)[1])
    bad = PackedPieces(
        packed.source_ids, packed.polygon_offsets, packed.ring_offsets, packed.coords[:-2]
    )
    with pytest.raises(ValueError):
        GridCoverage(1, cell=C).decode(bad)


def test_versions_chunks_and_no_piece_back_to_its_source():
    g = GridCoverage(1, cell=C)
    a, b = Point(0, 0).buffer(2.0), Point(1.5, 0).buffer(2.0)
    assert g.add_view(1, a) and g.version == 1
    assert not g.add_view(1, a)  # nothing new
    assert g.add_view(1, b) and g.version == 2
    assert g.merge_received(2, cells_of(Point(5, 5).buffer(1.0), C), version=7, sender_id=3)
    assert g.received_version(3) == 7 and g.version == 3
    _, to_1 = g.pieces_for(1, -1)
    assert [s for s, _ in to_1] == [2]  # its own never goes back to robot 1
    _, since_1 = g.pieces_for(5, 1)
    assert by_source(since_1)[1] == brute_cells(b) - brute_cells(a)
    whole = by_source(g.pieces_for(5, -1)[1])
    assert whole[1] == brute_cells(a) | brute_cells(b)
    assert whole[2] == as_set(cells_of(Point(5, 5).buffer(1.0), C))
    assert g.area() == pytest.approx(C * C * len(brute_cells(a.union(b)) | whole[2]))


def test_a_long_change_log_is_compacted_without_losing_cells():
    g = GridCoverage(1, cell=C, max_chunks=4)
    views = [box(k, 0, k + 1, 1) for k in range(12)]
    for v in views:
        g.add_view(1, v)
    assert len(g._chunks[1]) <= 4
    assert by_source(g.pieces_for(5, -1)[1])[1] == set().union(*map(brute_cells, views))
    # a requester at version 8 gets at least what came after (a superset at worst)
    got = by_source(g.pieces_for(5, 8)[1])[1]
    assert set().union(*map(brute_cells, views[8:])) <= got


def test_a_turns_pieces_merged_together_are_the_union_of_their_cells():
    rng = np.random.default_rng(5)
    pieces = {
        s: [Point(rng.uniform(0, 10, 2)).buffer(rng.uniform(1.5, 3.0)) for _ in range(4)]
        for s in (2, 3)
    }
    received = [
        (sender, 4 + sender, [(s, cells_of(pieces[s][k], C)) for s in (2, 3)])
        for k, sender in enumerate((2, 3, 4, 5))
    ]
    received.append((6, 1, [(1, cells_of(Point(0, 0).buffer(2), C))]))  # ours: ignored
    g = GridCoverage(1, cell=C)
    assert g.merge_received_together(received) == 2
    assert g.version == 2  # one change per source
    for s in (2, 3):
        truth = set().union(*(brute_cells(p) for p in pieces[s]))
        assert by_source(g.pieces_for(9, -1)[1])[s] == truth  # discs: the opening keeps all
    assert g.from_source(1).is_empty
    assert {k: g.received_version(k) for k in (2, 3, 4, 5, 6)} == {2: 6, 3: 7, 4: 8, 5: 9, 6: 1}
    # held back: only the sources in `now` merged, the others at a later call
    h = GridCoverage(1, cell=C)
    assert h.merge_received_together(received, now={2}) == 1
    assert h.from_source(3).is_empty
    assert h.merge_received_together([]) == 1 and not h.from_source(3).is_empty


def test_the_decisions_queries_against_brute_force():
    g = grid_with([(1, shapes()[0]), (2, shapes()[2]), (3, shapes()[4])])
    seen = set().union(*(brute_cells(s) for s in (shapes()[0], shapes()[2], shapes()[4])))
    views = [Point(x, 0.5).buffer(2.5) for x in (-4.0, 0.0, 3.0)] + [Polygon()]
    got = g.uncovered_areas(views)
    for v, area in zip(views, got):
        expected = 0 if v.is_empty else len(brute_cells(v) - seen)
        assert area == pytest.approx(expected * C * C)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-6, 6, size=(300, 2))
    expected = [(int(np.floor(x / C)), int(np.floor(y / C))) in seen for x, y in xy]
    assert g.covers_xy(xy[:, 0], xy[:, 1]).tolist() == expected
    # the geometry of the union: its area is the cells', its points the seen cells'
    u = g.union()
    assert u.area == pytest.approx(len(seen) * C * C)
    inside = shapely.contains_xy(u, (xy[:, 0] // C + 0.5) * C, (xy[:, 1] // C + 0.5) * C)
    assert inside.tolist() == expected


def test_a_chunks_wire_form_is_built_once_and_the_same_for_every_requester():
    g = grid_with([(2, shapes()[0]), (2, box(8, 8, 9, 12))])
    _, pieces = g.pieces_for(9, -1)
    first = g.serialise(pieces)
    ids = {id(r) for _, c in pieces for r in g._rings(c)}
    again = g.serialise(g.pieces_for(5, -1)[1])
    assert {id(r) for _, c in pieces for r in g._rings(c)} == ids  # kept, not rebuilt
    for a, b in zip(
        (first.source_ids, first.ring_offsets, first.coords),
        (again.source_ids, again.ring_offsets, again.coords),
    ):
        assert np.array_equal(a, b)


def brute_contains(g, cell=C):
    """Cells of g's bounding box whose centre shapely finds inside g."""
    x0, y0, x1, y1 = g.bounds
    i = np.arange(int(np.floor(x0 / cell)) - 2, int(np.ceil(x1 / cell)) + 2)
    j = np.arange(int(np.floor(y0 / cell)) - 2, int(np.ceil(y1 / cell)) + 2)
    ii, jj = (a.ravel() for a in np.meshgrid(i, j))
    inside = shapely.contains_xy(g, (ii + 0.5) * cell, (jj + 0.5) * cell)
    return set(zip(ii[inside].tolist(), jj[inside].tolist()))


@pytest.mark.parametrize("seed", range(8))
def test_any_polygon_is_decoded_to_the_cells_whose_centres_it_contains(seed):
    """Polygons with holes and many sides (a polygon-coverage sender's), and simplified
    bands, moved by random origins and frames: the row-by-row rasterisation of the
    decoder gives exactly shapely's point-in-polygon cells of the moved polygons."""
    rng = np.random.default_rng(seed)
    parts = []
    for _ in range(3):
        c = rng.uniform(-6, 6, 2)
        g = Point(c).buffer(rng.uniform(1.0, 3.5), quad_segs=int(rng.integers(2, 9)))
        hole = Point(c + rng.uniform(-0.5, 0.5, 2)).buffer(rng.uniform(0.2, 0.8))
        g = g.difference(hole) if rng.random() < 0.6 else g
        g = g.difference(box(*(c - 0.3), *(c + rng.uniform(0.5, 3.0, 2))))
        parts.append(g)
    pieces = [(2, parts[0]), (3, parts[1].union(parts[2]))]
    packed = serialise_pieces(pieces)
    lossy = GridCoverage(1, cell=C, wire_tolerance=0.1)
    band_pieces = [(5, cells_of(parts[0], C)), (6, cells_of(parts[1], C))]
    packed_bands = lossy.serialise(band_pieces)
    bands = {
        s: shapely.union_all([Polygon(r) for r in lossy._rings(cells)]) for s, cells in band_pieces
    }
    receiver = GridCoverage(9, cell=C)
    for origin, frame in (
        (rng.uniform(-3, 3, 2), None),
        (np.array([2 * C, -5 * C]), None),  # whole cells
        (None, np.array([*rng.uniform(-3, 3, 2), rng.uniform(-3, 3)])),
    ):

        def moved(g):
            if frame is None:
                return shapely.affinity.translate(g, *origin)
            turned = shapely.affinity.rotate(g, frame[2], origin=(0, 0), use_radians=True)
            return shapely.affinity.translate(turned, frame[0], frame[1])

        got = by_source(receiver.decode(packed, origin, frame))
        for s, g in pieces:
            assert got[s] == brute_contains(moved(g)), (s, origin, frame)
        got = by_source(receiver.decode(packed_bands, origin, frame))
        for s, g in bands.items():
            assert got[s] == brute_contains(moved(g)), (s, origin, frame)


def test_a_polygon_that_decodes_to_too_many_cells_is_refused():
    packed = serialise_pieces([(2, box(0, 0, 1000, 1000))])
    with pytest.raises(ValueError):
        GridCoverage(1, cell=C).decode(packed)


def test_garbage_on_the_wire_is_refused_or_decoded_never_a_crash():
    """Random offsets, sizes and coordinates (huge, tiny, self-crossing rings): decode
    raises ValueError or returns cells of the sources sent, nothing else."""
    rng = np.random.default_rng(11)
    g = GridCoverage(1, cell=C)
    refused = decoded = 0
    for _ in range(300):
        n_poly = int(rng.integers(0, 4))
        rings = rng.integers(1, 3, size=n_poly)
        sizes = rng.integers(3, 9, size=int(rings.sum()))
        scale = float(rng.choice([1.0, 50.0, 1e5, 1e9]))
        coords = rng.normal(0, scale, size=2 * int(sizes.sum()))
        if rng.random() < 0.1 and len(coords):
            coords[int(rng.integers(len(coords)))] = np.inf
        poly_off = np.concatenate([[0], np.cumsum(rings)])
        ring_off = np.concatenate([[0], np.cumsum(sizes)])
        if rng.random() < 0.2 and len(ring_off) > 1:
            ring_off[-1] += int(rng.integers(-2, 3))
        sources = rng.integers(2, 6, size=n_poly)
        packed = PackedPieces(sources, poly_off, ring_off, coords)
        try:
            out = g.decode(packed, rng.normal(0, 3, 2))
        except ValueError:
            refused += 1
            continue
        decoded += 1
        assert {s for s, _ in out} <= set(sources.tolist())
        for _, cells in out:
            assert cells.dtype == np.int64 and cells.shape[1] == 2
    assert refused > 0 and decoded > 0
    far = box(1e300, 0, 2e300, 1)  # finite, beyond any cell index: refused, not wrapped
    with pytest.raises(ValueError):
        g.decode(serialise_pieces([(2, far)]))


def test_the_opening_counts_the_cells_held_already():
    """A one-cell strip along a source's held cells is kept, an isolated one dropped:
    against a brute-force opening of the new and held cells together, within the new."""
    rng = np.random.default_rng(4)
    held_cells = {(i, j) for i in range(0, 8) for j in range(0, 6)}
    strip = {(8, j) for j in range(0, 6)}  # along the held block's right side
    alone = {(20, j) for j in range(0, 6)}  # one cell wide, far from everything
    specks = {tuple(c) for c in rng.integers(-5, 25, size=(40, 2)).tolist()}
    new = (strip | alone | specks) - held_cells
    from maslam_robot.coverage_grid import _Tiles

    held = _Tiles()
    held.add(np.array(sorted(held_cells), dtype=np.int64))
    s = new | held_cells
    expected = {
        (i, j)
        for i, j in new
        if any(
            {(i + di + a, j + dj + b) for a in (0, 1) for b in (0, 1)} <= s
            for di in (0, -1)
            for dj in (0, -1)
        )
    }
    got = as_set(opened(np.array(sorted(new), dtype=np.int64), held))
    assert got == expected
    assert strip <= got and not (alone & got)
    assert as_set(opened(np.array(sorted(new), dtype=np.int64))) & strip == set()  # alone: dropped
    # through merge_received: the strip extends source 2's area, the isolated one not
    g = GridCoverage(1, cell=C, open_against_held=True)
    g.merge_received(2, np.array(sorted(held_cells)), version=1)
    g.merge_received(2, np.array(sorted(strip | alone)), version=2)
    assert by_source(g.pieces_for(9, -1)[1])[2] == held_cells | strip
    g_old = GridCoverage(1, cell=C)  # (the default)
    g_old.merge_received(2, np.array(sorted(held_cells)), version=1)
    assert not g_old.merge_received(2, np.array(sorted(strip | alone)), version=2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_union_is_a_valid_geometry_with_exactly_the_cells_area_and_points(seed):
    # Row runs of cells sharing edges, holes and touching corners: the union must be a
    # valid (Multi)Polygon (make_valid of the raw runs dropped area), of the cells' area
    # and with the seen cells' centres inside, the others outside.
    rng = np.random.default_rng(seed)
    g = GridCoverage(1, cell=C)
    for k in range(6):
        ring = Point(rng.uniform(-4, 4, 2)).buffer(rng.uniform(1.0, 3.0))
        g.add_view(1 + k % 3, ring.difference(Point(rng.uniform(-4, 4, 2)).buffer(1.0)))
    g.add_cells(4, np.array([[40, 40], [41, 41], [42, 40]]))  # cells touching at corners
    cells = g._all.cells()
    u = g.union()
    assert u.is_valid, shapely.is_valid_reason(u)
    assert u.area == pytest.approx(len(cells) * C * C, rel=1e-9)
    assert shapely.make_valid(u).area == pytest.approx(u.area, rel=1e-9)
    lo, hi = cells.min(axis=0) - 2, cells.max(axis=0) + 3
    ii, jj = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]))
    box_cells = np.stack([ii.ravel(), jj.ravel()], axis=1)
    inside = shapely.contains_xy(u, (box_cells[:, 0] + 0.5) * C, (box_cells[:, 1] + 0.5) * C)
    assert inside.tolist() == g._all.contains(box_cells).tolist()


@pytest.mark.parametrize("seed", range(4))
def test_cells_split_by_source_as_a_pass_a_source_splits_them(seed):
    """_split_by (decode's split of the cells by source) against the pass a source it
    replaces: the same sources in order of first appearance, the same cells in order."""
    from maslam_robot.coverage_grid import _split_by

    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 400))
    owner = rng.choice(rng.integers(1, 30, 6), n) if n else np.zeros(0, np.int64)
    cells = rng.integers(-500, 500, (n, 2))
    reference = [(int(s), cells[owner == s]) for s in dict.fromkeys(owner.tolist())]
    got = _split_by(owner, cells)
    assert [s for s, _ in got] == [s for s, _ in reference]
    for (_, a), (_, b) in zip(got, reference):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("seed", range(4))
def test_tiles_hold_exactly_the_cells_added_across_many_tiles(seed):
    """_Tiles over pieces that cross many tiles (grouped by one sort): contains is
    membership in the set of the cells added, cell by cell, negative indices too."""
    from maslam_robot.coverage_grid import _Tiles, _unique

    rng = np.random.default_rng(seed)
    tiles, held = _Tiles(), set()
    for _ in range(6):
        piece = _unique(rng.integers(-300, 300, (int(rng.integers(1, 500)), 2)))
        new = piece[~tiles.contains(piece)]
        tiles.add(new)
        held |= as_set(new)
        probe = rng.integers(-310, 310, (700, 2))
        assert tiles.contains(probe).tolist() == [tuple(c) in held for c in probe.tolist()]
    assert tiles.count == len(held)
    assert as_set(tiles.cells()) == held


def _band_rings_band_by_band(cells, cell):
    """band_rings' rings built one band at a time (its former loop), from the same
    bands (bands_of): the reference of the rings' assembly."""
    band_runs, bounds = bands_of(cells)
    rings = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        band = band_runs[a:b]
        x0, x1 = band[:, 0] * cell, (band[:, 0] + band[:, 2]) * cell
        yc = (band[:, 1] + 0.5) * cell
        yb, yt = band[0, 1] * cell, (band[-1, 1] + 1) * cell
        left = np.column_stack([x0, yc])
        right = np.column_stack([x1, yc])[::-1]
        rings.append(
            np.concatenate(
                [[[x0[0], yb]], left, [[x0[-1], yt], [x1[-1], yt]], right]
                + [[[x1[0], yb], [x0[0], yb]]]
            )
        )
    return rings


@pytest.mark.parametrize("seed", range(6))
def test_band_rings_all_at_once_are_the_band_by_band_rings_bit_for_bit(seed):
    from maslam_robot.coverage_grid import _unique

    rng = np.random.default_rng(seed)
    shape = shapes()[seed % len(shapes())]
    cells = [cells_of(shape, C)]
    cells.append(rng.integers(-40, 40, (int(rng.integers(1, 300)), 2)))  # scattered
    for k in range(2):
        got = band_rings(_unique(cells[k]), C)
        want = _band_rings_band_by_band(_unique(cells[k]), C)
        assert len(got) == len(want) > 0
        for g, w in zip(got, want):
            assert g.shape == w.shape and g.dtype == w.dtype
            assert np.array_equal(g, w)
    assert band_rings(np.zeros((0, 2), np.int64), C) == []


def test_exteriors_read_at_once_are_each_polygons_exterior():
    from maslam_robot.coverage_grid import _exteriors, _polygons, _unique

    rng = np.random.default_rng(9)
    rings = band_rings(_unique(rng.integers(-30, 30, (400, 2))), C)
    polys = shapely.simplify(_polygons(rings), 0.1, preserve_topology=True)
    holed = np.array([Point(0, 0).buffer(3).difference(box(-1, -1, 1, 1)), box(0, 0, 1, 1)])
    for group in (polys, holed):
        got = _exteriors(group)
        want = [np.asarray(p.exterior.coords) for p in group]
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert g.dtype == w.dtype and np.array_equal(g, w)


def test_received_and_added_cells_are_counted_against_sets_of_cells():
    """The benchmark's counts (scale_bench: ``cov new``): every cell decoded from a
    reply, and of them the cells a merge added (new for the source, after the opening),
    against sets of cells; a piece received again adds nothing the second time."""
    sender, receiver = GridCoverage(2, cell=C), GridCoverage(1, cell=C)
    a, b = Point(1, 1).buffer(2.0), Point(3, 1).buffer(2.0)  # b overlaps a
    sender.add_view(2, a)
    first = sender.serialise(sender.pieces_for(1, -1)[1])
    sender.add_view(2, b)
    second = sender.serialise(sender.pieces_for(1, -1)[1])  # a's chunk again, and b's
    origin = (10.0, -4.0)  # whole cells: the cells move exactly
    moved_a = brute_cells(shapely.affinity.translate(a, *origin))
    moved_ab = brute_cells(shapely.affinity.translate(a.union(b), *origin))
    receiver.merge_received_together([(2, 1, receiver.decode(first, np.array(origin)))])
    assert receiver.received_cells == len(moved_a)
    assert receiver.received_cells_added == len(moved_a)  # a disc: the opening keeps all
    assert by_source(receiver.pieces_for(9, -1)[1])[2] == moved_a
    receiver.merge_received_together([(2, 2, receiver.decode(second, np.array(origin)))])
    assert receiver.received_cells == len(moved_a) + len(moved_ab)
    held = by_source(receiver.pieces_for(9, -1)[1])[2]
    assert moved_a < held <= moved_ab
    assert receiver.received_cells_added == len(held)  # a's cells were not added again
