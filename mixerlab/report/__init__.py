"""Report: a run file's measures against the paper, figures, the HTML/Markdown report and the fidelity ladder."""
