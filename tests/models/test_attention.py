import torch
from torch import nn

from zstl.models.attention import attend


def _mha(dropout: float) -> nn.MultiheadAttention:
    torch.manual_seed(0)
    return nn.MultiheadAttention(32, 4, dropout=dropout, batch_first=True)


def _inputs() -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(1)
    return torch.randn(3, 5, 32), torch.randn(3, 7, 32)


def test_eval_mode_is_the_module_itself():
    mha = _mha(0.1).eval()
    query, memory = _inputs()
    assert torch.equal(attend(mha, query, memory, memory), mha(query, memory, memory, need_weights=False)[0])


def test_training_path_computes_the_modules_attention():
    # p = 1e-9 rounds to no drop: the explicit path must equal the module's attention.
    mha = _mha(1e-9).train()
    query, memory = _inputs()
    expected = mha.eval()(query, memory, memory, need_weights=False)[0]
    mha.train()
    assert torch.allclose(attend(mha, query, memory, memory), expected, atol=1e-5)


def test_training_dropout_changes_the_output_and_passes_gradients():
    mha = _mha(0.5).train()
    query, memory = _inputs()
    query.requires_grad_(True)
    torch.manual_seed(2)
    first = attend(mha, query, memory, memory)
    torch.manual_seed(2)
    again = attend(mha, query, memory, memory)
    torch.manual_seed(3)
    other = attend(mha, query, memory, memory)
    assert first.shape == (3, 5, 32)
    assert torch.equal(first, again) and not torch.equal(first, other)
    first.sum().backward()
    assert query.grad is not None and torch.isfinite(query.grad).all() and mha.in_proj_weight.grad.abs().sum() > 0
