"""A sphinx-gallery image scraper for figures drawn without pyplot.

:mod:`startrack.plots` draws on figures of its own canvas (no pyplot state),
which sphinx-gallery's matplotlib scraper does not see. This scraper saves
every such :class:`matplotlib.figure.Figure` found in the example's namespace
after a code block, once.
"""

from __future__ import annotations

__all__ = ["scrape"]


def scrape(block, block_vars, gallery_conf):
    """Save the new pyplot-free figures of the example's namespace; return their reST."""
    from matplotlib.figure import Figure
    from sphinx_gallery.scrapers import figure_rst

    seen = block_vars.setdefault("startrack_figures", [])
    paths = []
    for value in list(block_vars["example_globals"].values()):
        if isinstance(value, Figure) and value.canvas.manager is None and not any(value is f for f in seen):
            seen.append(value)
            path = next(block_vars["image_path_iterator"])
            value.savefig(path, dpi=value.dpi)
            paths.append(path)
    return figure_rst(paths, gallery_conf["src_dir"])
