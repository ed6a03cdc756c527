import pytest
import torch
from torch import nn

from zstl.models.dropout import Dropout, dropout, keep_mask


def test_keep_mask_keeps_one_minus_p_of_the_elements():
    torch.manual_seed(0)
    n = 400_000
    kept = keep_mask((n,), 0.1).float().mean().item()
    assert abs(kept - 0.9) < 6 * (0.9 * 0.1 / n) ** 0.5  # six binomial standard deviations
    assert keep_mask((3, 5), 0.0).all() and not keep_mask((3, 5), 1.0).any()


def test_keep_mask_lanes_are_independent_of_their_position():
    torch.manual_seed(1)
    mask = keep_mask((200_000, 4), 0.5).float().mean(0)  # each column is one 16-bit lane of the words
    assert torch.all((mask - 0.5).abs() < 0.01)


def test_keep_mask_is_fixed_by_the_seed():
    torch.manual_seed(3)
    first = keep_mask((7, 9), 0.3)
    torch.manual_seed(3)
    assert torch.equal(first, keep_mask((7, 9), 0.3))


def test_dropout_scales_the_kept_elements_and_zeroes_the_rest():
    torch.manual_seed(0)
    x = torch.randn(64, 128)
    y = dropout(x, 0.25, True)
    kept = y != 0
    assert torch.allclose(y[kept], x[kept] / 0.75)
    assert 0.7 < kept.float().mean().item() < 0.8
    assert dropout(x, 0.25, False) is x and dropout(x, 0.0, True) is x
    assert torch.equal(dropout(x, 1.0, True), torch.zeros_like(x))


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_dropout_keeps_the_dtype_and_its_gradient_is_the_mask(dtype):
    torch.manual_seed(0)
    x = torch.randn(8, 33, dtype=dtype, requires_grad=True)
    y = dropout(x, 0.5, True)
    y.sum().backward()
    assert y.dtype == dtype
    assert torch.equal(x.grad, ((y != 0).to(dtype) * 2.0))


def test_module_is_parameter_free_and_identity_in_eval():
    module = Dropout(0.1)
    assert list(module.parameters()) == [] and "p=0.1" in repr(module)
    x = torch.randn(4, 4)
    assert module.eval()(x) is x
    with pytest.raises(ValueError, match="dropout probability"):
        Dropout(1.5)


def test_module_mean_matches_nn_dropout_in_expectation():
    torch.manual_seed(0)
    x = torch.ones(100_000)
    ours, theirs = Dropout(0.1).train()(x).mean().item(), nn.Dropout(0.1).train()(x).mean().item()
    assert abs(ours - 1.0) < 0.01 and abs(theirs - 1.0) < 0.01
