"""Reports: text summaries and the paper's error tables."""
