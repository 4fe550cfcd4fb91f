"""Network builders shared by the agents."""

from __future__ import annotations

import torch
from torch import nn

from tunekit.errors import TunekitError, unknown_name_message
from tunekit.limits import MAX_HIDDEN_LAYERS, MAX_HIDDEN_WEIGHTS, MAX_LAYER_WIDTH

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "leaky_relu": nn.LeakyReLU,
    "sigmoid": nn.Sigmoid,
    "identity": nn.Identity,
}


def make_activation(name: str | type[nn.Module] | None) -> nn.Module:
    """An activation module by name (``relu``, ``tanh``, ...), class, or None for identity."""
    if name is None:
        return nn.Identity()
    if isinstance(name, type) and issubclass(name, nn.Module):
        return name()
    if name not in ACTIVATIONS:
        raise TunekitError(unknown_name_message("activation", str(name), ACTIVATIONS))
    return ACTIVATIONS[name]()


def mlp(
    in_dim: int,
    hidden: list[int] | tuple[int, ...],
    out_dim: int,
    activation: str | type[nn.Module] = "relu",
    output_activation: str | type[nn.Module] | None = None,
) -> nn.Sequential:
    """A feed-forward network ``in_dim -> hidden[0] -> ... -> out_dim``.

    Args:
        in_dim: input features.
        hidden: widths of the hidden layers (the paper: ``[300, 600]``).
        out_dim: outputs.
        activation: activation after every hidden layer.
        output_activation: activation after the last layer (``tanh`` for a bounded actor), None for linear.

    Raises:
        TunekitError: ``hidden`` exceeds ``tunekit.limits`` (checked before anything is allocated).
    """
    hidden = list(hidden)
    too_wide = [w for w in hidden if not 1 <= w <= MAX_LAYER_WIDTH]
    weights = sum(a * b for a, b in zip(hidden, hidden[1:]))
    if len(hidden) > MAX_HIDDEN_LAYERS or too_wide or weights > MAX_HIDDEN_WEIGHTS:
        shown = hidden if len(hidden) <= 8 else [*hidden[:8], f"... ({len(hidden)} layers)"]
        raise TunekitError(f"hidden layers {shown}: a network has at most {MAX_HIDDEN_LAYERS} hidden layers of 1 to "
                           f"{MAX_LAYER_WIDTH} units and {MAX_HIDDEN_WEIGHTS:,} weights between them (tunekit.limits)")
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden:
        layers += [nn.Linear(width, size), make_activation(activation)]
        width = size
    layers.append(nn.Linear(width, out_dim))
    if output_activation is not None:
        layers.append(make_activation(output_activation))
    return nn.Sequential(*layers)


def init_output_layer(net: nn.Sequential, scale: float) -> None:
    """Draw the last linear layer's weights from ``N(0, scale^2)`` and zero its bias, in place.

    The actor of the Keras DDPG code the paper's Table A1 follows (yanpanlau/DDPG-Keras-Torcs,
    ``ActorNetwork.py``) initialises its output layer with ``normal(scale=1e-4)`` (Keras' default
    zero bias), so the untrained policy outputs about 0 rather than PyTorch's default spread.
    """
    last = [module for module in net if isinstance(module, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.normal_(0.0, scale)
        last.bias.zero_()


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging ``target <- tau * source + (1 - tau) * target``, in place."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


def adam_options(device: torch.device) -> dict[str, bool]:
    """Adam's fused implementation (one kernel over all parameters instead of a loop over tensors),
    on the CPU as on a GPU; the same update rule."""
    return {"fused": True} if torch.device(device).type in ("cpu", "cuda") else {}
