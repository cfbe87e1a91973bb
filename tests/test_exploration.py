"""DF-ExpEnse scoring and selection: shapes, invariances, edge cases, errors; BC-SR candidate provenance."""

from __future__ import annotations

import pytest
import torch

from lerobot_dfx.exploration.scoring import (
    CandidateSpec,
    exploration_terms,
    propose_noises,
    score_candidates,
    select_candidates,
)


@pytest.mark.parametrize("n,c,k", [(1, 1, 2), (4, 3, 10), (16, 7, 5), (2, 5, 2)])
@pytest.mark.parametrize("normalization", ["fleet", "agent", "none"])
def test_shapes_for_any_n_c_k(n, c, k, normalization):
    q = torch.randn(n, c, k)
    scores = score_candidates(q, 0.5, normalization=normalization)
    assert scores.shape == (n, c) and torch.isfinite(scores).all()
    assert select_candidates(scores).shape == (n,)


def test_matches_the_papers_equations_by_hand():
    q = torch.tensor([[[1.0, 3.0], [2.0, 2.0]], [[0.0, 4.0], [5.0, 7.0]]])  # N=2, C=2, K=2
    v = torch.tensor([[1.0, 2.0], [0.0, 5.0]])
    d = torch.tensor([[2**0.5, 0.0], [8**0.5, 2**0.5]])  # sample std over two heads
    v_bar = (v - v.mean()) / v.std(correction=0)
    d_bar = (d - d.mean()) / d.std(correction=0)
    torch.testing.assert_close(score_candidates(q, 0.7), v_bar + 0.7 * d_bar)
    terms = exploration_terms(q, 0.7, value="mean", normalization="none")
    torch.testing.assert_close(terms.v, q.mean(-1))
    torch.testing.assert_close(terms.e, q.mean(-1) + 0.7 * d)


@pytest.mark.parametrize("a,b", [(3.0, -7.0), (0.01, 100.0), (250.0, 0.5)])
def test_fleet_choices_are_invariant_to_positive_affine_maps_of_q(a, b):
    torch.manual_seed(0)
    q = torch.randn(6, 4, 10, dtype=torch.float64)  # float64: 0.01 * q + 100 would lose digits in float32
    base_choice = score_candidates(q, 0.5).argmax(-1)
    mapped = score_candidates(a * q + b, 0.5)
    assert torch.equal(mapped.argmax(-1), base_choice)
    torch.testing.assert_close(mapped, score_candidates(q, 0.5), rtol=1e-9, atol=1e-9)


def test_alpha_zero_picks_the_argmax_of_min_q():
    torch.manual_seed(1)
    q = torch.randn(5, 6, 10)
    for normalization in ("fleet", "agent", "none"):
        assert torch.equal(score_candidates(q, 0.0, normalization=normalization).argmax(-1), q.amin(-1).argmax(-1))


def test_fleet_normalization_couples_agents_but_agent_normalization_does_not():
    torch.manual_seed(2)
    q = torch.randn(3, 4, 10)
    other = q.clone()
    other[2] = other[2] * 5 + 3  # change only agent 2
    agent = score_candidates(q, 0.5, normalization="agent")
    torch.testing.assert_close(score_candidates(other, 0.5, normalization="agent")[:2], agent[:2])
    assert not torch.allclose(score_candidates(other, 0.5, normalization="fleet")[:2], score_candidates(q, 0.5)[:2])


def test_equal_values_standardize_to_zero_not_nan():
    q = torch.ones(2, 3, 4)
    assert torch.equal(score_candidates(q, 0.5), torch.zeros(2, 3))


def test_clear_errors():
    with pytest.raises(ValueError, match="K >= 2"):
        score_candidates(torch.randn(2, 3, 1), 0.5)
    with pytest.raises(ValueError, match="C >= 1"):
        score_candidates(torch.randn(2, 0, 4), 0.5)
    with pytest.raises(ValueError, match=r"\[N agents, C candidates, K heads\]"):
        score_candidates(torch.randn(3, 4), 0.5)
    q = torch.randn(2, 3, 4)
    q[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"NaN or infinite.*\[1, 2, 0\]"):
        score_candidates(q, 0.5)
    q[1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match="NaN or infinite"):
        score_candidates(q, 0.5)
    with pytest.raises(ValueError, match="value must be"):
        score_candidates(torch.randn(2, 3, 4), 0.5, value="max")
    with pytest.raises(ValueError, match="normalization must be"):
        score_candidates(torch.randn(2, 3, 4), 0.5, normalization="global")
    with pytest.raises(ValueError, match=r"p must be in \[0, M=3\]"):
        CandidateSpec(m=3, p=4)
    with pytest.raises(ValueError, match="M must be >= 1"):
        CandidateSpec(m=0, p=0)
    with pytest.raises(ValueError, match="temperature must be > 0"):
        select_candidates(torch.randn(2, 3), "sample", temperature=0.0)


def test_sample_selection_follows_the_softmax():
    scores = torch.tensor([[0.0, 1.0, 2.0]]).repeat(20000, 1)
    picks = select_candidates(scores, "sample", temperature=1.0, generator=torch.Generator().manual_seed(0))
    freq = torch.bincount(picks, minlength=3).float() / len(picks)
    torch.testing.assert_close(freq, torch.softmax(torch.tensor([0.0, 1.0, 2.0]), 0), atol=0.015, rtol=0)
    cold = select_candidates(scores[:100], "sample", temperature=1e-3, generator=torch.Generator().manual_seed(0))
    assert (cold == 2).all()


def test_m_counts_the_bcsr_candidates():
    spec = CandidateSpec(m=3, p=1)
    actor = torch.full((4, 2, 8, 2), 0.7)  # M - p = 2 actor samples per agent
    noises = propose_noises(actor, spec, generator=torch.Generator().manual_seed(0))
    assert noises.shape == (4, 3, 8, 2)  # exactly M candidates, p of them BC-SR
    assert spec.bcsr_mask().tolist() == [True, False, False]
    assert torch.equal(noises[:, 1:], actor)
    with pytest.raises(ValueError, match="expected 2 actor noises"):
        propose_noises(torch.zeros(4, 3, 8, 2), spec)


def test_bcsr_noise_is_standard_gaussian_not_the_actor():
    spec = CandidateSpec(m=2, p=1)
    actor = torch.full((5000, 1, 8, 2), 1.5)  # a saturated actor: b * tanh(large)
    noises = propose_noises(actor, spec, generator=torch.Generator().manual_seed(3))
    bcsr = noises[:, 0]
    assert abs(bcsr.mean().item()) < 0.02 and abs(bcsr.std().item() - 1.0) < 0.02
    assert (bcsr.abs() > 1.5).any()  # unbounded, unlike any tanh-squashed actor sample
