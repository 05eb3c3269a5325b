"""Triage: the categories (``categories``), each sample's category and candidate set (``samples``), re-deciding
them from a recording (``retriage``), the report and what it sums up (``report``, ``summaries``), two runs side
by side (``compare``), and the training split's label audit (``audit``)."""
