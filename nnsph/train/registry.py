"""The architectures `nnsph train --arch NAME` trains, by name.

Each is an `nnsph.train.loop.Architecture` defined beside its training pieces
(``nnsph/train/<name>.py``). A new one is listed here with `register`; code outside the package
(a trial in ``experiments/``) may call `register` itself before `nnsph.train.loop.fit`.
"""

from __future__ import annotations

from nnsph.train import gridsim, mlp, unet
from nnsph.train.loop import Architecture

_ARCHITECTURES: dict[str, Architecture] = {}
_ALIASES: dict[str, str] = {}


def register(arch: Architecture, aliases: tuple[str, ...] = ()) -> Architecture:
    """Make ``arch`` trainable by its name and ``aliases``; a name already taken is an error."""
    for name in (arch.name, *aliases):
        if name in _ARCHITECTURES or name in _ALIASES:
            raise ValueError(f"architecture name {name!r} is already registered")
    _ARCHITECTURES[arch.name] = arch
    _ALIASES.update({alias: arch.name for alias in aliases})
    return arch


def architecture(name: str) -> Architecture:
    """The architecture registered as ``name`` (or an alias); KeyError naming the known ones."""
    arch = _ARCHITECTURES.get(_ALIASES.get(name, name))
    if arch is None:
        known = "; ".join(f"{label}: {a.summary}" for label, a in zip(names(), _ARCHITECTURES.values()))
        raise KeyError(f"unknown architecture {name!r}; known: {known}")
    return arch


def names() -> list[str]:
    """Registered names, aliases in brackets after their architecture: ['mlp', 'unet (cnn)']."""
    return [n + "".join(f" ({a})" for a, t in _ALIASES.items() if t == n) for n in _ARCHITECTURES]


register(mlp.ARCH)
register(unet.ARCH, aliases=("cnn",))
register(gridsim.ARCH)
