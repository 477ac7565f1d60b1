"""Doctor's room: the masked bidirectional transformer (``model``), the network with its
value head and the joint loss of Eq. 6 (``network``), the TD targets (``value``), the
double check and its selection rules (``double_check``, ``selection``), and the methods
that train it (``method``: Doctor, and MTM, which is Doctor's network without the TD
term)."""
