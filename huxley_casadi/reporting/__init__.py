"""The reporting layer: the study report, its tables and figures, and the energetics tables.

One job per module:

* :mod:`.results` — read a study directory (:func:`load_results`);
* :mod:`.tables` — the article's Tables 2–5 beside this study's numbers;
* :mod:`.article` — the article's summary numbers with their sources, and ours computed
  the same way (cross-validation spread, repeat variation);
* :mod:`.recovery` — on virtual data, the verdict "recovered" / "not recovered: …";
* :mod:`.figures` — Fig. 2, the Table 4 heatmap and the shared Agg canvas;
* :mod:`.document` — the report itself (:func:`write_report`: ``report.md``, ``report.html``);
* :mod:`.markup` — report blocks rendered to Markdown and HTML;
* :mod:`.energetics_tables`, :mod:`.energetics_figures` — one animal's (or all animals')
  energetics tables and Fig. 3, Fig. 4 and work loops;
* :mod:`.quick_look` — a PNG of one recording;
* :mod:`.formatting` — number formatting, CSV cells, the order of the animals.

It sits above :mod:`huxley_casadi.problems` and below the workflows and commands, which it
never imports.
"""
from .document import build, write_report
from .markup import Block, F, H, L, P, T, to_html, to_markdown
from .results import Results, load_results
from .article import ARTICLE
from .tables import SHOW, SI_UNIT

__all__ = ["build", "write_report", "Block", "F", "H", "L", "P", "T", "to_html",
           "to_markdown", "Results", "load_results", "ARTICLE", "SHOW", "SI_UNIT"]
