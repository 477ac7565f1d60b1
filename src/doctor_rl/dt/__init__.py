"""Decision Transformer (Chen et al. 2021) in one place: its network, loss and policy
(``model``), DT with Doctor's double check (``check``; issue 38 item 6(a)) and the two
registered methods (``method``: ``dt``, ``dt_check``)."""
