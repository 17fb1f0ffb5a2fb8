"""The label table: a Qt model/view over the session's evented list of labels.

Columns: ``#`` (importance, 1 = most important), label (colour swatch and value), name, C1,
C2 (the label's own critical configurations, after Find), gained / lost (voxels, after a
preview; 12.5k style above 9999) and a lock box; the row's tooltip has the full name and
numbers. Rows are reordered by drag and drop, by the Top / Up / Down / Bottom buttons and by
Ctrl+Up / Ctrl+Down / Ctrl+Home / Ctrl+End; every move goes to the session
(:meth:`Session.move`), which invalidates the preview in one place. A filter box hides rows
(value or name). Clicking a header sorts the *view* only: the importance order (the ``#``
column) does not change, and the note under the table says so; click ``#`` to get back to the
importance order (drag and drop works in that view only). The count columns sort largest
first on the first click (the labels with the most configurations on top). A click anywhere in
a lock cell (or Space on the row) toggles the lock; the box is drawn centred.
"""

from __future__ import annotations

from qtpy.QtCore import QAbstractTableModel, QModelIndex, QSortFilterProxyModel, Qt, Signal
from qtpy.QtGui import QColor
from qtpy.QtWidgets import (
    QAbstractItemView,
    QApplication,
    QStyle,
    QStyledItemDelegate,
    QStyleOptionButton,
    QStyleOptionViewItem,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableView,
    QVBoxLayout,
    QWidget,
)

from ._text import lock_warning

__all__ = ["LabelTableModel", "LabelTableView", "LabelTableWidget", "COLUMNS"]

COLUMNS = ("#", "label", "name", "C1", "C2", "gained", "lost", "lock")
RANK, VALUE, NAME, C1, C2, GAINED, LOST, LOCK = range(len(COLUMNS))


def compact(v, sign=""):
    """1234 -> '1234', 12507 -> '12.5k', 1250000 -> '1.25M' (fits a narrow column)."""
    a = abs(int(v))
    if a < 10_000:
        text = f"{a}"
    elif a < 1_000_000:
        text = f"{a / 1000:.3g}k"
    else:
        text = f"{a / 1e6:.3g}M"
    return f"{sign}{text}" if a else "0"
SORT_ROLE = Qt.ItemDataRole.UserRole + 1
VALUE_ROLE = Qt.ItemDataRole.UserRole
TIPS = {
    RANK: "Importance: 1 = most important (only grows); the last only shrinks",
    VALUE: "Colour in the layer and label value",
    NAME: "Name (layer features or the label table file beside the image)",
    C1: "Critical C1 squares of this label's own binary image (after Find)",
    C2: "Critical C2 cubes of this label's own binary image (after Find)",
    GAINED: "Voxels that become this label in the preview",
    LOST: "Voxels that leave this label in the preview",
    LOCK: "Locked: never changed by the repair",
}


class LabelTableModel(QAbstractTableModel):
    """Rows = ``session.labels`` in importance order."""

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.session = session
        ev = session.labels.events
        ev.moving.connect(self._on_moving)
        ev.moved.connect(self._on_moved)
        ev.inserted.connect(self._reset)
        ev.removed.connect(self._reset)
        ev.changed.connect(self._reset)
        ev.reordered.connect(self._reset)
        session.changed.connect(self._on_session)
        self._moving = False

    def disconnect_session(self):
        ev = self.session.labels.events
        for sig, slot in ((ev.moving, self._on_moving), (ev.moved, self._on_moved),
                          (ev.inserted, self._reset), (ev.removed, self._reset),
                          (ev.changed, self._reset), (ev.reordered, self._reset),
                          (self.session.changed, self._on_session)):
            try:
                sig.disconnect(slot)
            except Exception:
                pass

    # --- following the session ------------------------------------------------------------

    def _on_moving(self, src, dest):
        # psygnal's move(src, dest) inserts before ``dest``: Qt's convention too
        if dest in (src, src + 1):
            return
        self._moving = self.beginMoveRows(QModelIndex(), src, src, QModelIndex(), dest)

    def _on_moved(self, *args):
        if self._moving:
            self._moving = False
            self.endMoveRows()
        self._changed_all(RANK, RANK)

    def _reset(self, *args):
        self.beginResetModel()
        self.endResetModel()

    def _on_session(self, what):
        if what in ("labels", "layer"):
            self._reset()
        elif what in ("sites", "preview", "accepted", "undone", "stale"):
            self._changed_all(C1, LOST)
        elif what == "locks":
            self._changed_all(LOCK, LOCK)

    def _changed_all(self, c0, c1):
        n = self.rowCount()
        if n:
            self.dataChanged.emit(self.index(0, c0), self.index(n - 1, c1))

    # --- Qt model ----------------------------------------------------------------------------

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.session.labels)

    def columnCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(COLUMNS)

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):
        if orientation == Qt.Orientation.Horizontal:
            if role == Qt.ItemDataRole.DisplayRole:
                return COLUMNS[section]
            if role == Qt.ItemDataRole.ToolTipRole:
                return TIPS[section]
            if role == Qt.ItemDataRole.InitialSortOrderRole:  # counts: largest first
                return (Qt.SortOrder.DescendingOrder if section in (C1, C2, GAINED, LOST)
                        else Qt.SortOrder.AscendingOrder)
        return None

    def entry(self, row):
        return self.session.labels[row]

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not index.isValid() or index.row() >= len(self.session.labels):
            return None
        e = self.entry(index.row())
        col = index.column()
        if role == VALUE_ROLE:
            return e.value
        if role == Qt.ItemDataRole.DisplayRole:
            if col == RANK:
                return str(index.row() + 1)
            if col == VALUE:
                return str(e.value)
            if col == NAME:
                return e.name
            if col in (C1, C2, GAINED, LOST):
                v = (e.c1, e.c2, e.gained, e.lost)[col - C1]
                if v is None:
                    return ""
                return compact(v, "+" if col == GAINED else "−" if col == LOST else "")
            return None
        if role == SORT_ROLE:
            if col == RANK:
                return index.row()
            if col == VALUE:
                return e.value
            if col == NAME:
                return e.name.lower()
            if col == LOCK:
                return int(e.locked)
            v = (e.c1, e.c2, e.gained, e.lost)[col - C1]
            return -1 if v is None else v
        if role == Qt.ItemDataRole.ForegroundRole and col in (GAINED, LOST) \
                and self.session.preview_stale:
            return QColor(128, 128, 128)  # the preview these come from is out of date
        if role == Qt.ItemDataRole.DecorationRole and col == VALUE:
            c = e.color
            if c is None:
                return None
            return QColor.fromRgbF(*[float(x) for x in c[:3]], 1.0)
        if role == Qt.ItemDataRole.CheckStateRole and col == LOCK \
                and self.session.locked_supported:
            return Qt.CheckState.Checked if e.locked else Qt.CheckState.Unchecked
        if role == Qt.ItemDataRole.TextAlignmentRole and col in (RANK, VALUE, C1, C2, GAINED,
                                                                 LOST):
            return int(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        if role == Qt.ItemDataRole.ToolTipRole:
            counts = ""
            if e.c1 is not None:
                counts += f"; C1 {e.c1:,}, C2 {e.c2:,}"
            if e.gained is not None:
                counts += f"; preview +{e.gained:,} / −{e.lost:,} voxels"
            return f"{e.title} — importance {index.row() + 1} of {self.rowCount()}{counts}"
        return None

    def setData(self, index, value, role=Qt.ItemDataRole.EditRole):
        if index.isValid() and index.column() == LOCK and \
                role == Qt.ItemDataRole.CheckStateRole and self.session.locked_supported:
            checked = value == Qt.CheckState.Checked or value == Qt.CheckState.Checked.value
            self.session.set_locked(self.entry(index.row()).value, bool(checked))
            self.dataChanged.emit(index, index)
            return True
        return False

    def flags(self, index):
        if not index.isValid():
            return Qt.ItemFlag.ItemIsDropEnabled
        f = (Qt.ItemFlag.ItemIsEnabled | Qt.ItemFlag.ItemIsSelectable
             | Qt.ItemFlag.ItemIsDragEnabled)
        if index.column() == LOCK and self.session.locked_supported:
            f |= Qt.ItemFlag.ItemIsUserCheckable
        return f

    def supportedDropActions(self):
        return Qt.DropAction.MoveAction

    def moveRows(self, src_parent, src, count, dst_parent, dst):
        """Qt's reordering entry point (``dst``: the row it goes before, in the old order)."""
        if count != 1 or src_parent.isValid() or dst_parent.isValid():
            return False
        n = len(self.session.labels)
        if not (0 <= src < n and 0 <= dst <= n) or dst in (src, src + 1):
            return False
        value = self.entry(src).value
        self.session.move(value, dst - 1 if dst > src else dst)
        return True


class _LockDelegate(QStyledItemDelegate):
    """The lock column: the box drawn in the middle of the cell, toggled by a click anywhere
    in the cell (Qt's own toggles only on the small box at the cell's left edge)."""

    def paint(self, painter, option, index):
        opt = QStyleOptionViewItem(option)
        self.initStyleOption(opt, index)
        state = index.data(Qt.ItemDataRole.CheckStateRole)
        style = opt.widget.style() if opt.widget is not None else QApplication.style()
        opt.features &= ~QStyleOptionViewItem.ViewItemFeature.HasCheckIndicator
        style.drawControl(QStyle.ControlElement.CE_ItemViewItem, opt, painter, opt.widget)
        if state is None:
            return
        box = QStyleOptionButton()
        size = style.subElementRect(QStyle.SubElement.SE_CheckBoxIndicator, box, opt.widget)
        box.rect = size
        box.rect.moveCenter(option.rect.center())
        checked = state in (Qt.CheckState.Checked, Qt.CheckState.Checked.value)
        box.state = (QStyle.StateFlag.State_Enabled if option.state & QStyle.StateFlag.State_Enabled
                     else QStyle.StateFlag.State_None)
        box.state |= QStyle.StateFlag.State_On if checked else QStyle.StateFlag.State_Off
        style.drawPrimitive(QStyle.PrimitiveElement.PE_IndicatorCheckBox, box, painter,
                            opt.widget)

    def editorEvent(self, event, model, option, index):
        if not (index.flags() & Qt.ItemFlag.ItemIsUserCheckable):
            return False
        t = event.type()
        if t == event.Type.MouseButtonRelease and event.button() == Qt.MouseButton.LeftButton:
            pass
        elif t == event.Type.KeyPress and event.key() in (Qt.Key.Key_Space, Qt.Key.Key_Select):
            pass
        elif t in (event.Type.MouseButtonPress, event.Type.MouseButtonDblClick):
            return event.button() == Qt.MouseButton.LeftButton  # no edit, no drag start here
        else:
            return False
        state = index.data(Qt.ItemDataRole.CheckStateRole)
        checked = state in (Qt.CheckState.Checked, Qt.CheckState.Checked.value)
        return model.setData(index, Qt.CheckState.Unchecked if checked else Qt.CheckState.Checked,
                             Qt.ItemDataRole.CheckStateRole)


class _Proxy(QSortFilterProxyModel):
    """Sorting and filtering of the view.

    Not a *dynamic* sort filter: Qt's re-checked every row of a change (the filter, in Python,
    and the sort data of every cell: 800 ``data`` calls, ~2.5 ms on 200 labels) for each count
    update, although the counts can change neither the filter (value and name) nor the order
    unless the view is sorted by a column that changed. :meth:`source_changed` re-sorts in
    that case only; moves, resets and the filter text are handled by Qt as before.
    """

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setSortRole(SORT_ROLE)
        self.setFilterCaseSensitivity(Qt.CaseSensitivity.CaseInsensitive)
        self.setDynamicSortFilter(False)
        self._text = ""

    def source_changed(self, top_left, bottom_right, *args):
        """Source cells changed: sort again if the view is sorted by one of their columns."""
        col = self.sortColumn()
        if col >= 0 and top_left.column() <= col <= bottom_right.column():
            self.sort(col, self.sortOrder())  # not dynamic: this sorts again

    def set_text(self, text):
        self._text = text.strip().lower()
        self.invalidateFilter()

    def filterAcceptsRow(self, row, parent):
        if not self._text:
            return True
        e = self.sourceModel().entry(row)
        return self._text in f"{e.value} {e.name}".lower()


class LabelTableView(QTableView):
    """The table; drops become ``Session.move`` calls (nothing is removed or copied)."""

    moved_by_drop = Signal(object, int)  # value, new position
    move_requested = Signal(str)  # "top", "up", "down", "bottom" (Ctrl+Home/Up/Down/End)

    _KEYS = {Qt.Key.Key_Up: "up", Qt.Key.Key_Down: "down", Qt.Key.Key_Home: "top",
             Qt.Key.Key_End: "bottom"}

    def keyPressEvent(self, event):
        where = self._KEYS.get(event.key())
        if where and event.modifiers() & Qt.KeyboardModifier.ControlModifier:
            self.move_requested.emit(where)
            event.accept()
            return
        cur = self.currentIndex()
        if event.key() == Qt.Key.Key_Space and cur.isValid() and cur.column() != LOCK and \
                not event.modifiers() & ~Qt.KeyboardModifier.KeypadModifier:
            lock = cur.sibling(cur.row(), LOCK)  # Space: lock / unlock the current row
            if lock.flags() & Qt.ItemFlag.ItemIsUserCheckable:
                state = lock.data(Qt.ItemDataRole.CheckStateRole)
                checked = state in (Qt.CheckState.Checked, Qt.CheckState.Checked.value)
                self.model().setData(lock, Qt.CheckState.Unchecked if checked
                                     else Qt.CheckState.Checked, Qt.ItemDataRole.CheckStateRole)
                event.accept()
                return
        super().keyPressEvent(event)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.setDragDropMode(QAbstractItemView.DragDropMode.InternalMove)
        self.setDefaultDropAction(Qt.DropAction.MoveAction)
        self.setDragDropOverwriteMode(False)
        self.setDropIndicatorShown(True)
        self.setAlternatingRowColors(False)  # napari's dark theme: white rows, pale text
        self.setWordWrap(False)
        # the middle: "ctx-lh-parcel062" keeps its number ("ctx-l…el062"); full name: tooltip
        self.setTextElideMode(Qt.TextElideMode.ElideMiddle)
        self.verticalHeader().setVisible(False)
        self.verticalHeader().setDefaultSectionSize(20)
        self.setSortingEnabled(True)
        self.setHorizontalScrollMode(QAbstractItemView.ScrollMode.ScrollPerPixel)

    def drop_target(self, pos):
        """(target row in the session's order, before=True/False) for a drop at ``pos``."""
        proxy = self.model()
        idx = self.indexAt(pos)
        n = proxy.rowCount()
        if not idx.isValid():
            return (len(proxy.sourceModel().session.labels), True) if n else (0, True)
        rect = self.visualRect(idx)
        below = pos.y() > rect.center().y()
        src_row = proxy.mapToSource(idx).row()
        return src_row + (1 if below else 0), True

    def dropEvent(self, event):
        proxy = self.model()
        sel = self.selectionModel().selectedRows()
        if event.source() is not self or not sel or not self.dragEnabled():
            event.ignore()
            return
        model = proxy.sourceModel()
        src = proxy.mapToSource(sel[0]).row()
        pos = event.position().toPoint() if hasattr(event, "position") else event.pos()
        dst, _ = self.drop_target(pos)
        value = model.entry(src).value
        if model.moveRows(QModelIndex(), src, 1, QModelIndex(), dst):
            self.moved_by_drop.emit(value, model.session.index_of(value))
        # never let Qt remove the dragged row afterwards (it is moved, not copied)
        event.setDropAction(Qt.DropAction.CopyAction)
        event.accept()
        self.setState(QAbstractItemView.State.NoState)
        self.viewport().update()


class LabelTableWidget(QWidget):
    """Filter box, the table, the move buttons and the note on sorting (the dock widget's
    label table; :class:`wellcomposed.labeltable.LabelTable` is the core's label-table file)."""

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.session = session
        self.model = LabelTableModel(session, self)
        self.proxy = _Proxy(self)
        self.proxy.setSourceModel(self.model)
        self.model.dataChanged.connect(self.proxy.source_changed)
        self.view = LabelTableView(self)
        self.view.setModel(self.proxy)
        self._lock_delegate = _LockDelegate(self.view)
        self.view.setItemDelegateForColumn(LOCK, self._lock_delegate)
        self.view.sortByColumn(RANK, Qt.SortOrder.AscendingOrder)
        header = self.view.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.Interactive)
        header.setSectionResizeMode(NAME, QHeaderView.ResizeMode.Stretch)
        header.setMinimumSectionSize(24)
        fm = self.view.fontMetrics()
        digits = fm.horizontalAdvance("0")
        # as narrow as their contents allow ("200", swatch + "1001", "4712", "+8705", "−2378",
        # the box): the name gets what is left
        for col, n in ((RANK, 3.0), (VALUE, 7.0), (C1, 4.3), (C2, 4.3), (GAINED, 5.4),
                       (LOST, 5.2), (LOCK, 3.4)):
            self.view.setColumnWidth(col, int(n * digits + 8))
        header.sortIndicatorChanged.connect(self._on_sort)

        self.filter = QLineEdit(self)
        self.filter.setPlaceholderText("Filter labels (value or name)…")
        self.filter.setClearButtonEnabled(True)
        self.filter.textChanged.connect(self._on_filter)

        self.top_button = QPushButton("⤒ Top")
        self.up_button = QPushButton("↑ Up")
        self.down_button = QPushButton("↓ Down")
        self.bottom_button = QPushButton("⤓ Bottom")
        for b in (self.top_button, self.up_button, self.down_button, self.bottom_button):
            b.setMinimumWidth(40)
        for b, tip in ((self.top_button, "Most important (Ctrl+Home)"),
                       (self.up_button, "One place up (Ctrl+Up)"),
                       (self.down_button, "One place down (Ctrl+Down)"),
                       (self.bottom_button, "Least important (Ctrl+End)")):
            b.setToolTip(tip)
        self.top_button.clicked.connect(lambda: self.move_selected("top"))
        self.up_button.clicked.connect(lambda: self.move_selected("up"))
        self.down_button.clicked.connect(lambda: self.move_selected("down"))
        self.bottom_button.clicked.connect(lambda: self.move_selected("bottom"))
        self.view.move_requested.connect(self.move_selected)

        self.note = QLabel("")
        self.note.setWordWrap(True)
        self.note.setVisible(False)

        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(2)
        layout.addWidget(self.filter)
        layout.addWidget(self.view, 1)
        row = QHBoxLayout()
        for b in (self.top_button, self.up_button, self.down_button, self.bottom_button):
            row.addWidget(b)
        layout.addLayout(row)
        layout.addWidget(self.note)
        self.view.moved_by_drop.connect(lambda value, row: self.select_value(value))
        self.view.selectionModel().currentRowChanged.connect(lambda *a: self._update_buttons())
        self.model.dataChanged.connect(lambda *a: self._update_buttons())  # locks, counts
        self.model.modelReset.connect(self._update_buttons)
        self._update_buttons()

    # --- selection -------------------------------------------------------------------------

    def selected_value(self):
        idx = self.view.currentIndex()
        if not idx.isValid():
            return None
        return self.proxy.data(idx, VALUE_ROLE)

    def select_value(self, value):
        try:
            row = self.session.index_of(value)
        except ValueError:
            return
        idx = self.proxy.mapFromSource(self.model.index(row, VALUE))
        if idx.isValid():
            self.view.setCurrentIndex(idx)
            self.view.scrollTo(idx)

    def move_selected(self, where):
        value = self.selected_value()
        if value is None or not self.isEnabled():
            return None
        s = self.session
        if where == "top":
            s.to_top(value)
        elif where == "bottom":
            s.to_bottom(value)
        else:
            s.move_by(value, -1 if where == "up" else +1)
        self.select_value(value)
        return s.index_of(value)

    # --- sorting and filtering -----------------------------------------------------------------

    @property
    def importance_view(self):
        """True when the rows show the importance order (sorted by #, ascending)."""
        h = self.view.horizontalHeader()
        return h.sortIndicatorSection() == RANK and \
            h.sortIndicatorOrder() == Qt.SortOrder.AscendingOrder

    def _on_sort(self, *args):
        self._update_buttons()

    def _on_filter(self, text):
        self.proxy.set_text(text)
        self._update_buttons()

    def _update_buttons(self):
        imp = self.importance_view
        self.view.setDragEnabled(imp and not self.proxy._text)
        self.view.setAcceptDrops(imp and not self.proxy._text)
        has = self.selected_value() is not None
        for b in (self.top_button, self.up_button, self.down_button, self.bottom_button):
            b.setEnabled(has)
        notes = []
        if not imp:
            col = COLUMNS[self.view.horizontalHeader().sortIndicatorSection()]
            notes.append(f"Sorted by {col} for viewing only: the importance order (#) is "
                         "unchanged. Click # to see it and to drag rows.")
        if self.proxy._text:
            shown = self.proxy.rowCount()
            notes.append(f"Filter: {shown} of {self.model.rowCount()} labels shown; "
                         "the hidden ones keep their place.")
        warn = lock_warning(self.session.labels)
        if warn:
            notes.append(warn)
        self.note.setText(" ".join(notes))
        self.note.setVisible(bool(notes))
