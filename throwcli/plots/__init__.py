"""PNG figures of each verb's results (matplotlib, Agg backend; written atomically): one module per verb."""
