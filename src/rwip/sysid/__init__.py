"""System identification (thesis §4.1): fits of the recorded episodes, Table 4.1, Fig 4-2.

Data-level: reads :class:`~rwip.data.episodes.EpisodeLog` records and never imports the
rig layer (the records are taken on a rig by the ``sysid_record`` stage).

* :mod:`rwip.sysid.fit` — k1, k2, b1, b2 from the free responses, b_w1, b_w2 from the
  spin-downs (:func:`~rwip.sysid.fit.identify`), and the record names;
* :mod:`rwip.sysid.tables` — Table 4.1 and Fig 4-2.

Nothing is imported here, so that the recording stage (which needs only the record
names) does not depend on the table code.
"""
