"""The generated report: every thesis table regenerated from this run's outputs, with
the thesis's published numbers (``thesis_values.yaml``) in adjacent columns.

Modules: :mod:`~rwip.report.published` (the thesis's numbers), :mod:`~rwip.report.inputs`
(tolerant reading of the upstream stages' files), :mod:`~rwip.report.tables` (the
tables), :mod:`~rwip.report.methods` (methods and errata, from the configuration),
:mod:`~rwip.report.build` (the whole report and the stage's metrics) and
:mod:`~rwip.report.render` (Markdown and self-contained HTML). The ``report`` stage is
:mod:`rwip.stages.report`; ``docs/report.md`` describes the result.

Nothing is imported here, so that ``rwip.report.render`` stays cheap to import alone.
"""
