"""The reporting layer: the study report, its tables and figures, and the energetics tables.

One job per module:

* :mod:`.results` — read a study directory (:func:`load_results`);
* :mod:`.tables` — the article's Tables 2–5 beside this study's numbers;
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
from .tables import PUBLISHED, SHOW, SI_UNIT

__all__ = ["build", "write_report", "Block", "F", "H", "L", "P", "T", "to_html",
           "to_markdown", "Results", "load_results", "PUBLISHED", "SHOW", "SI_UNIT"]
