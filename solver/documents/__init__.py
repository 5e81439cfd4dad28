"""The documents every layer exchanges, one typed schema each."""
