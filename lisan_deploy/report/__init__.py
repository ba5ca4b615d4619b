"""lisan-report: a sweep's results as the paper reports them (Table 2, Fig. 2, 4 and 5). Torch-free."""
