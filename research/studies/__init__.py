"""One module per study: its fits over seeds and its Markdown table."""
