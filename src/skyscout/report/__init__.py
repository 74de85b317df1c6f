"""Reports: figures and tables written into run folders (matplotlib, Agg back end)."""
