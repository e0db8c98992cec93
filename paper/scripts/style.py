"""One style for every figure of the paper reproduction (used by figures.py).

* one colour and one marker per scene, the same in every figure (Okabe-Ito colours, safe
  for colour-blind readers and in grey-scale print): :func:`scene_kw`;
* the paper's values and laws as labelled black reference lines (:data:`PAPER_LINE`),
  our fits as thin lines in the scene colour (:func:`fit_kw`);
* mathtext symbols as in the paper (:data:`SYM`);
* sequential colours for a parameter such as gamma (:func:`sequence_colors`);
* legends without duplicate entries (:func:`legend`), panel letters (:func:`panel`);
* PNG (200 dpi) and PDF of every figure, the run label (QUICK, FULL) in a corner
  (:func:`save`).
"""

import os

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np

#: colour and marker of each scene (frictionless: filled circle / triangle; frictional:
#: open square / diamond, so a frictional point on top of its frictionless twin -- same
#: radii, same seeds -- stays visible; bi-dispersed blue / orange, poly-dispersed green /
#: vermillion)
SCENES = {
    "BL": {"color": "#0072B2", "marker": "o", "filled": True},
    "BN": {"color": "#E69F00", "marker": "s", "filled": False},
    "PL": {"color": "#009E73", "marker": "^", "filled": True},
    "PN": {"color": "#D55E00", "marker": "D", "filled": False},
}
_OTHER = {"color": "#555555", "marker": "x", "filled": True}

#: the paper's reference values and laws: black, dashed
PAPER_LINE = {"color": "k", "ls": "--", "lw": 1.0, "zorder": 3}
#: a second reference (e.g. BL beside another scene): black, dotted
REFERENCE_LINE = {"color": "k", "ls": ":", "lw": 1.0, "zorder": 3}

#: mathtext symbols as in the paper
SYM = {
    "delta": r"$\phi - \phi_J$",
    "x_m": r"$\bar{x}\,/\,\bar{\sigma}$",
    "p": r"$p\,/\,k_n$",
    "g1": r"$g_1$",
    "gamma": r"$\gamma$",
    "xi": r"$\xi$",
    "xi_after": r"$\xi'$",
    "xi_affine": r"$\xi_{\mathrm{aff}}$",
    "Xi_c": r"$\Xi_c\,/\,\gamma$",
    "Xi_v": r"$\Xi_v\,/\,\gamma$",
    "W_c": r"$\gamma\, W_{CC}$",
    "W_v": r"$\gamma\, W_{VV}$",
    "Z": r"$Z$",
    "dphi": r"$\delta\phi$",
}
for _c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v"):
    SYM[_c] = f"${_c[0]}_{_c[2]}$"
for _c in ("A_c", "B_c", "V_c", "A_v", "B_v", "V_v"):
    SYM[_c] = f"${_c[0]}_{_c[2]}$"

RC = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 9,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.frameon": False,
    "legend.handlelength": 1.8,
    "lines.markersize": 4,
    "lines.linewidth": 1.0,
    "axes.linewidth": 0.7,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "mathtext.fontset": "cm",
    "font.family": "serif",
    "savefig.bbox": "tight",
}


def use():
    """Apply the style to matplotlib (call once, before making figures)."""
    mpl.rcParams.update(RC)


def scene_kw(name, line=False, **extra):
    """Keyword arguments drawing scene ``name``: colour, marker, label (marker only by
    default; ``line=True`` for a connected series)."""
    st = SCENES.get(name, _OTHER)
    kw = {"color": st["color"], "marker": st["marker"], "label": name,
          "ls": "-" if line else "none", "mfc": st["color"] if st["filled"] else "white",
          "mec": st["color"], "mew": 0.9}
    kw.update(extra)
    return kw


def fit_kw(name, **extra):
    """A fitted law of scene ``name``: thin line in the scene colour."""
    kw = {"color": SCENES.get(name, _OTHER)["color"], "ls": "-", "lw": 0.8, "marker": "none"}
    kw.update(extra)
    return kw


def sequence_colors(n, cmap="viridis"):
    """``n`` distinguishable colours of a sequential colour map (dark to light)."""
    return [plt.get_cmap(cmap)(v) for v in np.linspace(0.0, 0.85, max(n, 1))]


def legend(ax, **kw):
    """A legend with one entry per label (later duplicates dropped)."""
    handles, labels = ax.get_legend_handles_labels()
    seen, h2, l2 = set(), [], []
    for h, lab in zip(handles, labels):
        if lab and not lab.startswith("_") and lab not in seen:
            seen.add(lab)
            h2.append(h)
            l2.append(lab)
    if h2:
        ax.legend(h2, l2, **kw)


def panel(ax, letter):
    """Panel letter (a), (b), ... in the upper left corner, inside the axes."""
    ax.text(0.03, 0.96, f"({letter})", transform=ax.transAxes, va="top", ha="left",
            fontsize=9, fontweight="bold", zorder=10,
            bbox={"boxstyle": "square,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})


def save(fig, out, name, label, index, title=""):
    """Write ``name``.png (200 dpi) and ``name``.pdf; the run label goes in the corner.

    ``index[name]`` lists the files written (figures.json).
    """
    if title:
        fig.suptitle(title, fontsize=9)
    fig.text(0.995, 0.005, label, ha="right", va="bottom", fontsize=7, color="0.4")
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(os.path.join(out, f"{name}.{ext}"), dpi=200)
    plt.close(fig)
    index[name] = [f"{name}.png", f"{name}.pdf"]


def sci(x, digits=1):
    """``x`` in mathtext scientific notation, e.g. ``3.3\\times10^{-5}`` (no dollars)."""
    x = float(x)
    if x == 0 or not np.isfinite(x):
        return f"{x:g}"
    e = int(np.floor(np.log10(abs(x))))
    m = x / 10 ** e
    if round(m, digits) >= 10:
        m, e = m / 10, e + 1
    if e == 0:
        return f"{m:.{digits}f}"
    mant = f"{m:.{digits}f}"
    if float(mant) == 1.0:
        return f"10^{{{e}}}"
    return rf"{mant}\times10^{{{e}}}"
