"""Multi-head attention as explicit projections and ``scaled_dot_product_attention``, computed on
the parameters of an ``nn.MultiheadAttention`` (so checkpoints keep their keys).

Splitting attention into :func:`key_values` (from the memory alone) and :func:`attend` (a query
against given keys and values) is what lets the serving graphs compute the keys and values of
F_bev once per plan instead of at every decoder step, and attend from the last context row
only. Training runs the same two functions, so the served computation is the trained one.
The exported graph has one projection per operand and no ``need_weights`` branches.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def split_heads(x: Tensor, heads: int) -> Tensor:
    """[B, L, D] -> [B, H, L, D/H]."""
    batch, length, dim = x.shape
    return x.reshape(batch, length, heads, dim // heads).transpose(1, 2)


def merge_heads(x: Tensor) -> Tensor:
    """[B, H, L, D/H] -> [B, L, D]."""
    batch, heads, length, head_dim = x.shape
    return x.transpose(1, 2).reshape(batch, length, heads * head_dim)


class ProjectedAttention(nn.Module):
    """An ``nn.MultiheadAttention``'s parameters as a query and a key/value projection.

    The exported form (:func:`unpack_attention`): slicing ``in_proj_weight`` at run time
    would make every call of an exported graph copy its projection weights (onnxruntime does
    not fold a multi-output Split of an initializer), and a graph that only needs the query
    part would still carry the key/value part.
    """

    def __init__(self, attn: nn.MultiheadAttention) -> None:
        super().__init__()
        dim = attn.embed_dim
        self.embed_dim, self.num_heads, self.dropout = dim, attn.num_heads, attn.dropout
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        with torch.no_grad():
            self.query.weight.copy_(attn.in_proj_weight[:dim])
            self.query.bias.copy_(attn.in_proj_bias[:dim])
            self.key_value.weight.copy_(attn.in_proj_weight[dim:])
            self.key_value.bias.copy_(attn.in_proj_bias[dim:])
        self.out_proj = attn.out_proj


Attention = nn.MultiheadAttention | ProjectedAttention


def unpack_attention(module: nn.Module) -> nn.Module:
    """Replace every ``nn.MultiheadAttention`` under ``module`` by its
    :class:`ProjectedAttention` (in place; same results)."""
    for name, child in list(module.named_children()):
        if isinstance(child, nn.MultiheadAttention):
            setattr(module, name, ProjectedAttention(child))
        else:
            unpack_attention(child)
    return module


def _project_query(attn: Attention, query: Tensor) -> Tensor:
    if isinstance(attn, ProjectedAttention):
        return attn.query(query)
    dim = attn.embed_dim
    return F.linear(query, attn.in_proj_weight[:dim], attn.in_proj_bias[:dim])


def key_value_projection(attn: Attention) -> tuple[Tensor, Tensor]:
    """The key/value projection of ``attn``: weight [2D, D] (keys' rows, then values') and
    bias [2D]."""
    if isinstance(attn, ProjectedAttention):
        weight, bias = attn.key_value.weight, attn.key_value.bias
    else:
        dim = attn.embed_dim
        weight = attn.in_proj_weight[dim:]
        bias = None if attn.in_proj_bias is None else attn.in_proj_bias[dim:]
    return weight, torch.zeros(weight.shape[0], dtype=weight.dtype) if bias is None else bias


def _project_key_value(attn: Attention, memory: Tensor) -> Tensor:
    if isinstance(attn, ProjectedAttention):
        return attn.key_value(memory)
    return F.linear(memory, *key_value_projection(attn))


def merged_key_values(attn: Attention, memory: Tensor) -> tuple[Tensor, Tensor]:
    """Keys and values of ``memory`` [B, N, D] for ``attn``, heads not split: two [B, N, D]."""
    keys, values = _project_key_value(attn, memory).split(attn.embed_dim, dim=-1)
    return keys, values


def key_values(attn: Attention, memory: Tensor) -> tuple[Tensor, Tensor]:
    """Keys and values of ``memory`` [B, N, D] for ``attn``: two [B, H, N, D/H] tensors."""
    keys, values = merged_key_values(attn, memory)
    return split_heads(keys, attn.num_heads), split_heads(values, attn.num_heads)


def attend(
    attn: Attention,
    query: Tensor,
    keys: Tensor,
    values: Tensor,
    bias: Tensor | None = None,
) -> Tensor:
    """``attn(query, memory, memory)`` given the memory's :func:`key_values`.

    query [B, L, D]; keys, values [B, H, N, D/H]; bias: additive, broadcast to [B, H, L, N]
    (e.g. a key bias as [B, 1, 1, N]). Returns [B, L, D].
    """
    q = _project_query(attn, query)
    dropout = attn.dropout if attn.training else 0.0
    out = F.scaled_dot_product_attention(
        split_heads(q, attn.num_heads), keys, values, attn_mask=bias, dropout_p=dropout
    )
    return attn.out_proj(merge_heads(out))
