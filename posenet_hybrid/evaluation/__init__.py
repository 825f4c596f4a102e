"""Error measures (thesis Eq. 4.29, 5.40, Table 4.1) and reports."""
