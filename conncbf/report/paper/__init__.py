"""The paper report (:func:`.build.write_paper`): the paper's figures in its pgfplots layouts, its
claims and the finding of :mod:`.variants`.

* :mod:`.specs`    -- the paper's figures as data (panels, data files, experiments, axes, labels)
* :mod:`.tables`   -- specs + runs -> the CSV numbers, resolved panels and robot snapshots
* :mod:`.figures`  -- panels -> tikzpicture source and PNG previews
* :mod:`.variants` -- the λ2-row-only finding; :mod:`.summary` -- the claims, summary.md / .csv
"""
