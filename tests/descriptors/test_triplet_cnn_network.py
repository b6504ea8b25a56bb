"""The CNN of section 4.2 and the triplet loss of eq. 10."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from shapebench.descriptors.triplet_cnn.network import (  # noqa: E402
    DescriptorCNN,
    TripletNetwork,
    batch_negative_loss,
    count_parameters,
    triplet_loss,
)


def test_parameter_count_is_25500_layer_by_layer():
    cnn = DescriptorCNN()
    per_layer = {name: sum(p.numel() for p in layer.parameters())
                 for name, layer in cnn.named_children()}
    assert per_layer == {"conv1": 200, "conv2": 3620, "conv3": 7240, "conv4": 14440}
    assert count_parameters(cnn) == 25_500


def test_output_is_160_dimensional():
    cnn = DescriptorCNN().eval()
    out = cnn(torch.randn(5, 1, 64, 64))
    assert out.shape == (5, 160)


def test_layer_sizes_match_the_paper():
    """31x31 after stage 1, 14x14 after stage 2, 6x6 after 3, 2x2 after 4."""
    cnn = DescriptorCNN()
    x = torch.randn(2, 1, 64, 64)
    F = torch.nn.functional
    s1 = F.max_pool2d(F.relu(cnn.conv1(x)), 2)
    s2 = F.max_pool2d(F.relu(cnn.conv2(s1)), 3, stride=2)
    s3 = F.max_pool2d(F.relu(cnn.conv3(s2)), 2)
    s4 = F.max_pool2d(F.relu(cnn.conv4(s3)), 2)
    assert [tuple(s.shape[1:]) for s in (s1, s2, s3, s4)] == [
        (20, 31, 31), (20, 14, 14), (40, 6, 6), (40, 2, 2)]
    # the module (which pools before the ReLU) gives exactly the paper's order
    assert torch.equal(cnn(x), torch.flatten(s4, 1))


def test_triplet_network_has_one_shared_parameter_set():
    net = TripletNetwork()
    assert count_parameters(net) == 25_500
    assert len(list(net.parameters())) == 8  # 4 weights + 4 biases, once
    x = torch.randn(3, 1, 64, 64)
    za, zp, zn = net(x, x.clone(), x.clone())
    assert torch.equal(za, zp) and torch.equal(za, zn)
    # every branch's gradient lands in the same tensors
    net.zero_grad()
    _, zp, _ = net(torch.randn(3, 1, 64, 64), x, torch.randn(3, 1, 64, 64))
    zp.sum().backward()
    assert net.cnn.conv1.weight.grad is not None
    assert float(net.cnn.conv1.weight.grad.abs().sum()) > 0


def test_triplet_loss_is_eq_10():
    za = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    zp = torch.tensor([[0.3, 0.4], [0.0, 0.0], [1.0, 1.0]])  # d+ = 0.5, 0, 0
    zn = torch.tensor([[0.6, 0.8], [2.0, 0.0], [1.0, 1.3]])  # d- = 1.0, 2, 0.3
    expected = [max(0.0, 0.5 - 1.0 + 0.5), max(0.0, 0 - 2 + 0.5), max(0.0, 0 - 0.3 + 0.5)]
    per = triplet_loss(za, zp, zn, alpha=0.5, reduction="none")
    assert per.tolist() == pytest.approx(expected, abs=1e-5)
    assert float(triplet_loss(za, zp, zn, reduction="sum")) == pytest.approx(sum(expected),
                                                                              abs=1e-5)
    assert float(triplet_loss(za, zp, zn)) == pytest.approx(sum(expected) / 3, abs=1e-5)
    with pytest.raises(ValueError, match="reduction"):
        triplet_loss(za, zp, zn, reduction="median")


def test_loss_gradient_is_finite_when_descriptors_coincide():
    za = torch.zeros(4, 160, requires_grad=True)
    loss = triplet_loss(za, za.detach().clone(), torch.ones(4, 160))
    loss.backward()
    assert torch.isfinite(za.grad).all()


def test_dropout_is_optional_and_inactive_in_eval():
    cnn = DescriptorCNN(dropout=0.5)
    x = torch.randn(4, 1, 64, 64)
    cnn.eval()
    assert torch.equal(cnn(x), cnn(x))
    cnn.train()
    torch.manual_seed(0)
    a = cnn(x)
    torch.manual_seed(1)
    b = cnn(x)
    assert not torch.equal(a, b)


def test_optional_unit_length_output_adds_no_parameters():
    cnn = DescriptorCNN(l2_normalize=True).eval()
    assert count_parameters(cnn) == 25_500
    z = cnn(torch.randn(6, 1, 64, 64))
    assert z.shape == (6, 160)
    assert torch.allclose(z.norm(dim=1), torch.ones(6), atol=1e-5)


def test_two_channel_input_only_widens_the_first_layer():
    cnn = DescriptorCNN(in_channels=2).eval()
    assert count_parameters(cnn) == 25_500 + 20 * 9  # conv1 gains one 3 x 3 filter per output
    assert cnn(torch.randn(3, 2, 64, 64)).shape == (3, 160)


def test_signature_skip_is_a_linear_map_of_the_first_tile_added_to_z():
    torch.manual_seed(0)
    cnn = DescriptorCNN(in_channels=2, signature_skip=True).eval()
    plain = DescriptorCNN(in_channels=2).eval()
    assert count_parameters(cnn) == count_parameters(plain) + 2 * 32 * 32 * 160 + 160
    plain.load_state_dict({k: v for k, v in cnn.state_dict().items() if not k.startswith("skip")})
    x = torch.randn(4, 2, 64, 64)
    tile = x[:, :, :32, :32].reshape(4, -1)
    expected = plain(x) + tile @ cnn.skip.weight.T + cnn.skip.bias
    torch.testing.assert_close(cnn(x), expected, rtol=1e-5, atol=1e-5)
    # only the first tile (r_1) reaches the skip path
    y = x.clone()
    y[:, :, 32:, :] += 1.0
    torch.testing.assert_close(cnn(y) - plain(y), cnn(x) - plain(x), rtol=1e-5, atol=1e-5)
    assert DescriptorCNN().skip is None


def test_batch_negative_loss_is_the_mean_hinge_over_valid_negatives():
    """Against a loop over anchors and candidates: every positive or negative of the batch
    more than R (here 1 in the scaled units) from the anchor's positive, plus the
    triplet's own negative, enters ``max(0, d+ - d- + alpha)``; the loss is their mean."""
    import numpy as np

    g = torch.Generator().manual_seed(0)
    b, d, alpha = 7, 5, 0.5
    za, zp, zn = (torch.randn(b, d, generator=g) for _ in range(3))
    points = torch.rand(b, 2, 3, generator=g) * 3.0
    points[2, 1] = points[2, 0]  # an own negative at the positive: still counted
    got = batch_negative_loss(za, zp, zn, points, alpha)

    A, P, N, X = (t.double().numpy() for t in (za, zp, zn, points))
    candidates = np.concatenate([P, N])
    where = np.concatenate([X[:, 0], X[:, 1]])
    terms = []
    for i in range(b):
        d_pos = np.linalg.norm(A[i] - P[i])
        for j in range(2 * b):
            if j == b + i or np.linalg.norm(where[j] - X[i, 0]) > 1.0:
                terms.append(max(0.0, d_pos - np.linalg.norm(A[i] - candidates[j]) + alpha))
    assert b < len(terms) < 2 * b * b  # more than the own negatives, fewer than all
    assert float(got) == pytest.approx(np.mean(terms), rel=1e-5)


def test_batch_negative_loss_with_no_other_valid_negative_is_eq_10():
    g = torch.Generator().manual_seed(1)
    za, zp, zn = (torch.randn(6, 4, generator=g) for _ in range(3))
    points = torch.zeros(6, 2, 3)  # all points together: only the own negatives count
    assert float(batch_negative_loss(za, zp, zn, points, 0.5)) == pytest.approx(
        float(triplet_loss(za, zp, zn, 0.5, "mean")), rel=1e-6)
