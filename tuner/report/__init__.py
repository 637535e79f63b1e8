"""What a benchmark writes: markdown tables, figures and the output folder."""
