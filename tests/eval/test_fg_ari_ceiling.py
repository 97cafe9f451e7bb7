"""scripts/fg_ari_ceiling.py: the FG-ARI of hand-made robot splits against hand-computed values."""

import pytest
import torch


def _labels():
    """A 4 × 4 image: cube A (label 1) in row 0, cube B (2) in row 1, the robot (3) in rows 2-3."""
    return torch.tensor([[1] * 4, [2] * 4, [3] * 4, [3] * 4])


def test_the_robot_as_one_entity_scores_one_and_in_two_halves_two_thirds(load_script):
    fac = load_script("fg_ari_ceiling")
    lab = _labels()
    whole = torch.zeros(8, dtype=torch.long)
    assert fac.assignment_ari(lab, 3, whole) == pytest.approx(1.0)
    # halves of 4 + 4: Σ C(n_ij, 2) = 4·6 = 24 = Σ_a; Σ_b = 6 + 6 + 28 = 40; E = 24·40/120 = 8;
    # ARI = (24 − 8) / (½(24 + 40) − 8) = 2/3
    halves = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    assert fac.assignment_ari(lab, 3, halves) == pytest.approx(2 / 3)


def test_largest_piece_holds_its_share_of_one_end_and_cuts_the_rest(load_script):
    fac = load_script("fg_ari_ceiling")
    coords = torch.nonzero(_labels() == 3).float()  # rows 2, 2, 2, 2, 3, 3, 3, 3
    assign = fac.largest_piece(coords, 0.75, rest_pieces=5)
    assert assign.tolist() == [0, 0, 0, 0, 0, 0, 1, 3]  # 6 of 8 in piece 0, then 2 runs of one
    # Σ C(n_ij, 2) = 6 + 6 + 15 = 27 = Σ_a; Σ_b = 40; E = 9; ARI = 18 / (33.5 − 9)
    assert fac.assignment_ari(_labels(), 3, assign) == pytest.approx(18 / 24.5)


def test_split_pieces_finds_two_separate_clusters(load_script):
    fac = load_script("fg_ari_ceiling")
    coords = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [20.0, 20.0], [20.0, 21.0], [21.0, 20.0]])
    assign = fac.split_pieces(coords, 2, torch.Generator().manual_seed(0))
    assert assign[:3].unique().numel() == 1 and assign[3:].unique().numel() == 1
    assert assign[0] != assign[3]


def test_plot_metric_tradeoff_averages_each_group_and_writes_the_figure(load_script, tmp_path):
    from dlp3d.eval.results import make_result, write_result

    pmt = load_script("plot_metric_tradeoff")
    for i, (r, a) in enumerate([(0.9, 0.2), (0.7, 0.4)]):
        rec = make_result(
            protocol="recon",
            table="t",
            dataset="d",
            paper_dataset="D",
            method="m",
            paper_method="M",
            setting="",
            seed=i,
            preset="cpu",
            per_sample={"object_recall": [r], "fg_ari": [a]},
            higher_is_better={},
        )
        write_result(tmp_path / f"g{i}.json", rec)
    s = pmt.group_stats([str(tmp_path / "g0.json"), str(tmp_path / "g1.json")], "object_recall", "fg_ari")
    assert s["n"] == 2 and s["x"] == pytest.approx(0.8) and s["y"] == pytest.approx(0.3)
    assert s["x_std"] == pytest.approx(2**0.5 / 10)  # std of (0.9, 0.7) with ddof=1: 0.1414
    assert s["y_std"] == pytest.approx(2**0.5 / 10)
    assert pmt.group_stats([str(tmp_path / "g0.json")], "object_recall", "fg_ari")["x_std"] == 0.0
    out = tmp_path / "t.png"
    assert pmt.main([f"both={tmp_path}/g*.json", "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    with pytest.raises(SystemExit):
        pmt.main([f"none={tmp_path}/missing*.json", "--out", str(out)])
