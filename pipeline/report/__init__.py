"""Reports for reviewers: one jinja2 template rendered to a self-contained HTML file (figures
inline as SVG) and, from the same HTML, to PDF with WeasyPrint.

    inputs = load_inputs(ingest_dir, kinematics_dir, fit_dir, validation_dir)   # data.py (reads)
    context = build_context(inputs, params, provenance)                          # build.py
    html = render_html(context); pdf = render_pdf(html, params)                 # render.py

Every input may be absent: its section then says "not available: <why>".
"""
