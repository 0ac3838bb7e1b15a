"""The command-line interface: one module per verb over the library; ``app`` assembles them."""
