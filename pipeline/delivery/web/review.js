// The review page of a `ganhead run` (OUT/index.html): cards from the manifest embedded in the
// page, sorting and filtering by status, and a 3D view of each avatar's glb with its morph
// targets on sliders (review/viewer.bundle.js: three.js). No network: everything it loads lies
// under OUT. State a test (or a person) can read is written into data-* attributes.
(function () {
  'use strict';

  const data = JSON.parse(document.getElementById('ganhead-manifest').textContent);
  const avatars = data.avatars;
  const grid = document.getElementById('cards');
  const statusFilter = document.getElementById('filter-status');
  const sortKey = document.getElementById('sort-key');
  const search = document.getElementById('search');
  const shown = document.getElementById('shown');

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined) continue;
      if (k === 'class') node.className = v;
      else if (k === 'text') node.textContent = v;
      else if (k.startsWith('data-')) node.setAttribute(k, v);
      else node[k] = v;
    }
    for (const c of children) if (c !== null && c !== undefined) node.append(c);
    return node;
  }

  function bytes(n) {
    if (n === null || n === undefined) return '–';
    if (n < 1024) return `${n} B`;
    if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KiB`;
    return `${(n / 1024 / 1024).toFixed(2)} MiB`;
  }

  // passed: validation passed with no warnings; warnings: passed with warnings; failed; pending
  function reviewStatus(a) {
    if (a.status === 'pending') return 'pending';
    if (a.status === 'failed' || (a.validation && a.validation.passed === false)) return 'failed';
    if (a.validation && a.validation.warnings && a.validation.warnings.length) return 'warnings';
    return 'passed';
  }

  function luminance(a) {
    const tone = a.params && a.params.skin_tone;
    if (!tone) return -1;
    const [r, g, b] = tone.rgb;
    return 0.2126 * r + 0.7152 * g + 0.0722 * b;
  }

  const STATUS_ORDER = { failed: 0, warnings: 1, pending: 2, passed: 3 };
  const SORTS = {
    index: (a) => a.index,
    id: (a) => a.id,
    status: (a) => STATUS_ORDER[reviewStatus(a)] * 1e6 + a.index,
    faces: (a) => -((a.lods && a.lods[0] && a.lods[0].faces) || 0),
    size: (a) => -((a.params && a.params.sizes && a.params.sizes.total) || 0),
    skin: (a) => -luminance(a),
    beta: (a) => -((a.params && a.params.betas && a.params.betas.norm) || 0),
  };

  function table(rows) {
    const t = el('table', { class: 'facts' });
    for (const [k, v] of rows) t.append(el('tr', {}, el('th', { text: k }), el('td', {}, v)));
    return t;
  }

  function card(a) {
    const status = reviewStatus(a);
    const p = a.params || {};
    const files = a.files || {};
    const issues = (a.validation && a.validation.issues) || [];
    const warnings = (a.validation && a.validation.warnings) || [];
    const thumb = files.thumbnail
      ? el('img', { src: files.thumbnail, alt: `${a.id} thumbnail`, loading: 'lazy', class: 'thumb' })
      : el('div', { class: 'thumb missing', text: 'no thumbnail' });
    const badge = el('span', { class: `badge ${status}`, text: status });
    const issueList = el('ul', { class: 'issues' });
    for (const id of issues) issueList.append(el('li', { class: 'error', text: id }));
    for (const id of warnings) issueList.append(el('li', { class: 'warning', text: id }));
    const tone = p.skin_tone
      ? el('span', {}, el('span', { class: 'swatch', style: `background:${p.skin_tone.hex}` }), ` ${p.skin_tone.hex}`)
      : '–';
    const betas = p.betas ? `‖β‖ ${p.betas.norm} (${p.betas.count}); ${p.betas.head.join(', ')}, …` : '–';
    const params = table([
      ['source', a.scan ? `${a.source}: ${a.scan}` : a.source],
      ['seed', a.seed === null ? '–' : String(a.seed)],
      ['β', betas],
      ['skin tone', tone],
      ['parts', (p.parts || []).join(', ') || '–'],
    ]);
    const lods = el('table', { class: 'lods' });
    lods.append(el('tr', {}, el('th', { text: 'LOD' }), el('th', { text: 'faces' }), el('th', { text: 'points' }), el('th', { text: 'texture' })));
    for (const lod of a.lods || []) {
      lods.append(el('tr', {}, el('td', { text: lod.name }), el('td', { text: String(lod.faces) }), el('td', { text: String(lod.points) }), el('td', { text: lod.texture_size ? `${lod.texture_size}²` : '–' })));
    }
    const sizes = p.sizes || {};
    const roles = Object.keys(sizes).filter((k) => k !== 'total');
    const sizeRows = [...roles, ...('total' in sizes ? ['total'] : [])].map((k) => [k, bytes(sizes[k])]);
    const links = el('div', { class: 'links' });
    for (const role of ['usd', 'glb']) if (files[role]) links.append(el('a', { href: files[role], text: files[role].split('/').pop() }));
    const view = el('button', { type: 'button', class: 'view3d', text: '3D view', disabled: !files.glb });
    view.addEventListener('click', () => openViewer(a));
    const node = el(
      'article',
      { class: `card ${status}`, id: `card-${a.id}`, 'data-id': a.id, 'data-status': status, 'data-glb': files.glb || '' },
      el('header', {}, el('h2', { text: a.id }), badge),
      thumb,
      a.error ? el('p', { class: 'error', text: a.error }) : null,
      issueList,
      params,
      lods,
      sizeRows.length ? table(sizeRows) : null,
      el('div', { class: 'actions' }, view, links),
    );
    return node;
  }

  const cards = new Map(avatars.map((a) => [a.id, card(a)]));

  function update() {
    const want = statusFilter.value;
    const text = search.value.trim().toLowerCase();
    const key = SORTS[sortKey.value] || SORTS.index;
    const order = avatars.slice().sort((x, y) => {
      const kx = key(x);
      const ky = key(y);
      return kx < ky ? -1 : kx > ky ? 1 : x.index - y.index;
    });
    let n = 0;
    grid.replaceChildren();
    for (const a of order) {
      const ok = (want === 'all' || reviewStatus(a) === want) && (!text || a.id.toLowerCase().includes(text));
      if (!ok) continue;
      grid.append(cards.get(a.id));
      n += 1;
    }
    shown.textContent = `${n} of ${avatars.length} avatars`;
    grid.dataset.shown = String(n);
  }

  for (const control of [statusFilter, sortKey]) control.addEventListener('change', update);
  search.addEventListener('input', update);
  update();

  // ---------------------------------------------------------------- the 3D viewer (one at a time)
  const dialog = document.getElementById('viewer');
  const canvas = document.getElementById('viewer-canvas');
  const title = document.getElementById('viewer-title');
  const note = document.getElementById('viewer-note');
  const sliders = document.getElementById('morphs');
  const morphFilter = document.getElementById('morph-filter');
  let viewer = null;

  function slider(i, name) {
    const input = el('input', { type: 'range', min: '0', max: '1', step: '0.01', value: '0', 'data-morph': name, 'data-index': String(i) });
    const value = el('output', { text: '0.00' });
    input.addEventListener('input', () => {
      const now = viewer.setMorph(i, Number(input.value));
      value.textContent = now.toFixed(2);
      dialog.dataset.lastMorph = name;
      dialog.dataset.lastInfluence = String(now);
    });
    return el('label', { class: 'morph', 'data-morph': name }, el('span', { text: name }), input, value);
  }

  async function openViewer(a) {
    dialog.dataset.avatar = a.id;
    dialog.dataset.state = 'loading';
    delete dialog.dataset.error;
    title.textContent = `${a.id} — ${a.files.glb}`;
    sliders.replaceChildren();
    morphFilter.value = '';
    if (!dialog.open) dialog.showModal();
    if (location.protocol === 'file:') {
      dialog.dataset.state = 'error';
      dialog.dataset.error = 'file-url';
      note.textContent =
        'Browsers do not let a page opened from disk read the glb files beside it. Serve this folder instead: ' +
        'ganhead review <this folder> (or python -m http.server --directory <this folder> 8000), ' +
        'then open http://localhost:8000/';
      return;
    }
    note.textContent = 'loading…';
    try {
      if (!viewer) viewer = new window.GanheadViewer.Viewer(canvas);
      const info = await viewer.load(a.files.glb);
      if (dialog.dataset.avatar !== a.id) return; // another card was opened meanwhile
      viewer.morphs.forEach((m, i) => sliders.append(slider(i, `${m.mesh.name}/${m.name}`)));
      note.textContent = `${info.meshes.length} meshes, ${info.bones.length} bones, ${info.morphTargets.length} morph targets, ${info.textures} textures`;
      dialog.dataset.meshes = String(info.meshes.length);
      dialog.dataset.bones = info.bones.join(',');
      dialog.dataset.morphs = String(info.morphTargets.length);
      dialog.dataset.textures = String(info.textures);
      dialog.dataset.state = 'loaded';
    } catch (err) {
      dialog.dataset.state = 'error';
      dialog.dataset.error = String(err && err.message ? err.message : err);
      note.textContent = `could not load ${a.files.glb}: ${dialog.dataset.error}`;
      console.error(`review: ${a.id}: ${dialog.dataset.error}`);
    }
  }

  morphFilter.addEventListener('input', () => {
    const text = morphFilter.value.trim().toLowerCase();
    for (const label of sliders.children) label.hidden = !!text && !label.dataset.morph.toLowerCase().includes(text);
  });
  document.getElementById('viewer-close').addEventListener('click', () => dialog.close());
  dialog.addEventListener('close', () => {
    dialog.dataset.state = 'closed';
  });
  window.addEventListener('resize', () => viewer && dialog.open && viewer.resize());
  document.body.dataset.ready = 'true';
})();
