"""The report of a study: the paper's Figs. 4-6, the finger drawn, tables
against the paper, one offline HTML page (``build.build_report``).

``figures`` plots (matplotlib, Agg), ``tables`` computes the tables and the
numbers the page quotes, ``build`` gathers the data and writes the page.
"""
