"""The run plots (fitness, mu, EAV against frames; behavior spaces as Figure 6) and the best team's GIF, as files."""

from __future__ import annotations

from pathlib import Path

import torch


def _pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (plots are only ever written to files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:
    """Lay out, write as a 110 dpi PNG and close ``fig``."""
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def plot_series(
    history: list[dict[str, float]], names: list[str], path: str | Path, *, title: str, ylabel: str
) -> Path | None:
    """Plot metrics of ``history`` (dicts with a "frames" entry) named in ``names`` against frames."""
    plt = _pyplot()
    present = [n for n in names if any(n in h for h in history)]
    if not present:
        return None
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name in present:
        pts = [(h["frames"], h[name]) for h in history if name in h and "frames" in h]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], label=name.split("/")[-1], marker="." if len(pts) < 30 else None)
    ax.set_xlabel("frames (team-environment steps)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def plot_behavior_spaces(
    spaces: dict[int, tuple[torch.Tensor, torch.Tensor]], class_names: tuple[str, ...], path: str | Path, *, title: str
) -> Path | None:
    """Figure 6 style: each class's elite archive in its 2-D behavior space, colored by Phi.

    Args:
        spaces: class id -> (descriptors (n, d), Phi (n,)) (``Algorithm.behavior_spaces()``); None is returned
            when it is empty.
    """
    plt = _pyplot()
    shown = [(c, d, phi) for c, (d, phi) in sorted(spaces.items()) if d.shape[0] > 0]
    if not shown:
        return None
    fig, axes = plt.subplots(1, len(shown), figsize=(3.4 * len(shown), 3.2), squeeze=False)
    for ax, (c, d, phi) in zip(axes[0], shown, strict=True):
        d, phi = d.detach().cpu(), phi.detach().cpu()
        y = d[:, 1] if d.shape[1] > 1 else d[:, 0] * 0
        top = float(phi.max())
        sc = ax.scatter(d[:, 0], y, c=phi, cmap="viridis", vmin=0.0, vmax=top if top > 0 else 1.0, s=12)
        ax.set_title(f"{class_names[c]} ({d.shape[0]} elites)", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(sc, ax=ax, fraction=0.046, label="Phi")
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def save_gif(frames, path: str | Path, *, fps: int = 8) -> Path:
    """Write (T, H, W, 3) uint8 frames as an animated GIF (Pillow)."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    path = Path(path)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
