"""Drake models generated from the project's definitions: blocks, grippers, table."""
